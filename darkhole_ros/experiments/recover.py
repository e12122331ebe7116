"""Rebuild readable rosbag2 bags from MCAP files a crash left without their summary
(``darkhole-recover``; what ``mcap recover`` and ``ros2 bag reindex`` do for theirs).

The recorder writes and flushes its MCAP chunk at every ``wfsc/step`` record, so a bag
whose writer was killed holds every complete chunk; the truncated tail (a chunk cut in
the middle) is dropped. Records are read as the MCAP specification lays them out
(https://mcap.dev/spec: opcode u8, length u64, then the content, little-endian).
"""

from __future__ import annotations

import argparse
import shutil
import struct
import sys
from dataclasses import dataclass
from pathlib import Path

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import DECOMPRESSORS, get_qos
from rosbags.typesys import Stores, get_typestore

from darkhole_ros.commandline import OneLineParser

__all__ = ["RecoveredBag", "read_truncated_mcap", "recover_bag", "bags_to_recover", "recover_main"]

_MAGIC = b"\x89MCAP0\r\n"
_SCHEMA, _CHANNEL, _MESSAGE, _CHUNK = 0x03, 0x04, 0x05, 0x06
TRUNCATED_SUFFIX = ".truncated"


@dataclass
class RecoveredBag:
    """What a truncated MCAP still holds: ``channels`` ``{id: (topic, schema name, metadata)}``
    and ``messages`` ``[(channel id, log time [ns], data)]`` in file order."""

    channels: dict[int, tuple[str, str, bytes]]
    messages: list[tuple[int, int, bytes]]


class _Cursor:
    """Little-endian reads from ``data`` that raise ``EOFError`` past its end."""

    def __init__(self, data: bytes) -> None:
        self.data, self.position = data, 0

    def take(self, size: int) -> bytes:
        if self.position + size > len(self.data):
            raise EOFError
        chunk = self.data[self.position:self.position + size]
        self.position += size
        return chunk

    def unpack(self, layout: str) -> tuple:
        return struct.unpack(f"<{layout}", self.take(struct.calcsize(f"<{layout}")))

    def string(self) -> str:
        return self.take(self.unpack("I")[0]).decode()

    def sized(self, layout: str = "I") -> bytes:
        return self.take(self.unpack(layout)[0])

    @property
    def done(self) -> bool:
        return self.position >= len(self.data)


def _records(cursor: _Cursor):
    """``(opcode, content)`` of every complete record; stops at the first cut one."""
    while not cursor.done:
        try:
            opcode, length = cursor.unpack("BQ")
            content = cursor.take(length)
        except EOFError:
            return
        yield opcode, content


def _read_records(cursor: _Cursor, bag: RecoveredBag, schemas: dict[int, str]) -> None:
    for opcode, content in _records(cursor):
        record = _Cursor(content)
        if opcode == _SCHEMA:
            schema_id, = record.unpack("H")
            schemas[schema_id] = record.string()
        elif opcode == _CHANNEL:
            channel_id, schema_id = record.unpack("HH")
            topic, _encoding = record.string(), record.string()
            bag.channels[channel_id] = (topic, schemas[schema_id], record.sized())
        elif opcode == _MESSAGE:
            channel_id, _sequence, log_time, _publish_time = record.unpack("HIQQ")
            bag.messages.append((channel_id, log_time, content[record.position:]))
        elif opcode == _CHUNK:
            _start, _end, size, _crc = record.unpack("QQQI")
            compression = record.string()
            if compression not in DECOMPRESSORS:
                raise ValueError(f"chunk compression {compression!r} is not supported")
            _read_records(_Cursor(DECOMPRESSORS[compression](record.sized("Q"), size)), bag, schemas)


def read_truncated_mcap(path: Path) -> RecoveredBag:
    """Channels and messages of the complete records of the MCAP file ``path``.

    Raises
    ------
    ValueError
        When ``path`` does not start with the MCAP magic.
    """
    data = path.read_bytes()
    bag = RecoveredBag({}, [])
    if _MAGIC.startswith(data):  # killed before its first bytes reached the disk: an empty bag
        return bag
    if not data.startswith(_MAGIC):
        raise ValueError(f"{path}: not an MCAP file (no MCAP magic at its start)")
    _read_records(_Cursor(data[len(_MAGIC):]), bag, {})
    return bag


def recover_bag(folder: Path) -> int:
    """Rebuild the rosbag2 bag ``folder`` (``<name>.mcap`` without ``metadata.yaml``) as a
    complete bag in place, the original kept as ``<name>.mcap.truncated``; returns the
    number of messages recovered."""
    mcap = folder / f"{folder.name}.mcap"
    recovered = read_truncated_mcap(mcap)
    typestore = get_typestore(Stores.ROS2_KILTED)
    staging = folder.with_name(f".{folder.name}.recovering")
    shutil.rmtree(staging, ignore_errors=True)
    with Writer(staging, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {
            channel_id: writer.add_connection(topic, msgtype, typestore=typestore,
                                              offered_qos_profiles=get_qos(metadata))
            for channel_id, (topic, msgtype, metadata) in recovered.channels.items()}
        for channel_id, log_time, data in recovered.messages:
            writer.write(connections[channel_id], log_time, data)
    mcap.rename(staging / f"{mcap.name}{TRUNCATED_SUFFIX}")
    shutil.rmtree(folder)
    staging.rename(folder)
    return len(recovered.messages)


def bags_to_recover(path: Path) -> list[Path]:
    """The bag folders under ``path`` (a run folder, its ``bag/`` or one bag) that have an
    MCAP file but no ``metadata.yaml``."""
    if (path / f"{path.name}.mcap").exists():
        candidates = [path]
    else:
        root = path / "bag" if (path / "bag").is_dir() else path
        candidates = sorted(folder for folder in root.iterdir() if folder.is_dir())
    return [folder for folder in candidates
            if (folder / f"{folder.name}.mcap").is_file() and not (folder / "metadata.yaml").exists()]


def recover_main(argv: list[str] | None = None) -> int:
    """``darkhole-recover``: rebuild every truncated bag of the given folders."""
    parser = OneLineParser(prog="darkhole-recover", description=__doc__.splitlines()[0],
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("paths", nargs="+", type=Path, help="run folders (OUT of run_loop) or bag folders")
    args = parser.parse_args(argv)
    for path in args.paths:
        if not path.is_dir():
            parser.error(f"{path}: not a folder")
    for path in args.paths:
        found = bags_to_recover(path)
        if not found:
            print(f"{path}: no bag to recover (every bag has its metadata.yaml)")
        for folder in found:
            try:
                count = recover_bag(folder)
            except (OSError, ValueError) as error:
                print(f"darkhole-recover: error: {error}", file=sys.stderr)
                return 2
            print(f"{folder}: recovered {count} messages; the original is "
                  f"{folder / (folder.name + '.mcap' + TRUNCATED_SUFFIX)}")
    return 0


if __name__ == "__main__":
    sys.exit(recover_main())

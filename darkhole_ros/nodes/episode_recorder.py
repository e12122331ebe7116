"""``episode_recorder``: every contract topic into a rosbag2 bag (MCAP, via rosbags).

Raw subscriptions hand the serialized CDR bytes straight to the writer (no
re-serialization). Beside the bag go copies of the parameter files and
``episodes.yaml`` (seed and start stamp of every ``bench/episode``), rewritten at each
episode. SIGINT/SIGTERM close the writer, so the bag is always readable.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import yaml
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState

from .contract import TOPICS, reader_qos, record_values
from .params import declare_value
from .runtime import run_node

__all__ = ["EpisodeRecorder", "main", "ros_type_name"]


def ros_type_name(message_type: type) -> str:
    """``sensor_msgs/msg/Image`` for the Python class of a message."""
    return f"{message_type.__module__.split('.')[0]}/msg/{message_type.__name__}"


class EpisodeRecorder(Node):
    """Records :data:`darkhole_ros.nodes.contract.TOPICS` into ``<output>/bag``."""

    drain_on_shutdown = True

    def __init__(self) -> None:
        super().__init__("episode_recorder")
        output = declare_value(self, "output", "episode_bag", "folder that receives bag/, episodes.yaml "
                               "and the parameter files; bag/ must not exist yet", read_only=True)
        topics = declare_value(self, "topics", list(TOPICS), "contract topics to record", read_only=True)
        files = declare_value(self, "config_files", [""], "parameter files copied beside the bag",
                              read_only=True)
        self._output = Path(output)
        self._output.mkdir(parents=True, exist_ok=True)
        for name in filter(None, files):
            if Path(name).resolve() != (self._output / Path(name).name).resolve():
                shutil.copy(name, self._output / Path(name).name)
        unknown = sorted(set(topics) - set(TOPICS))
        if unknown:
            raise ValueError(f"topics: {unknown} are not contract topics ({sorted(TOPICS)})")
        self._episodes: list[dict] = []
        self._writer = Writer(self._output / "bag", version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        typestore = get_typestore(Stores.ROS2_KILTED)
        for topic in topics:
            message_type = TOPICS[topic][0]
            connection = self._writer.add_connection(self.resolve_topic_name(topic),
                                                     ros_type_name(message_type), typestore=typestore)
            self.create_subscription(message_type, topic, self._writer_callback(topic, connection),
                                     reader_qos(topic),
                                     raw=True)
        self.get_logger().info(f"recording {len(topics)} topics into {self._output / 'bag'}")

    def _writer_callback(self, topic: str, connection):
        def callback(data: bytes) -> None:
            self._writer.write(connection, self.get_clock().now().nanoseconds, data)
            if topic == "bench/episode":
                self._on_episode(deserialize_message(data, JointState))
        return callback

    def _on_episode(self, message: JointState) -> None:
        stamp = message.header.stamp
        self._episodes.append({"seed": int(record_values(message)["seed"]),
                               "stamp": {"sec": stamp.sec, "nanosec": stamp.nanosec}})
        (self._output / "episodes.yaml").write_text(yaml.safe_dump({"episodes": self._episodes}))

    def close(self) -> None:
        """Flush and close the bag (called on shutdown)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
            self.get_logger().info(f"bag closed: {self._output / 'bag'}")


def main(args: list[str] | None = None) -> int:
    """Console script ``episode_recorder``."""
    return run_node(EpisodeRecorder, args)


if __name__ == "__main__":
    raise SystemExit(main())

"""The dashboard's web server: one page and one WebSocket on 127.0.0.1, in a thread of its own.

Built on the ``websockets`` package alone (no web framework): plain HTTP requests get the
page's three files from the installed package (``darkhole_ros/dashboard/static``: no CDN,
nothing fetched from outside), ``/ws`` upgrades to the WebSocket that carries the frames
of :mod:`.frames`. A page that connects gets its source's snapshot, then every new frame.

Binary frames are flow-controlled per page: after a batch of them the server sends
``{"kind": "batch"}`` and waits until the page has drawn them and answers ``{"ack": true}``;
meanwhile a source only marks which kind has a newer array (:meth:`DashboardServer.touch`),
and the frame is made (:meth:`FrameSource.latest`) when the page is ready for it. A page
therefore never falls behind the loop (it is sent at most what it draws, the newest state
each time) and the arrays a page is too slow to draw are never even decoded. Text frames
(step records, the node table) are all sent, in order.
"""

from __future__ import annotations

import asyncio
import errno
import json
import socket
import threading
from collections import deque
from http import HTTPStatus
from importlib.resources import files
from typing import Protocol

from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from .frames import Frame, text_frame

__all__ = ["DashboardServer", "FrameSource", "check_port", "DEFAULT_PORT", "HOST"]

HOST = "127.0.0.1"  # the page is served on loopback only (see the README for a remote view)
DEFAULT_PORT = 8765
_STATIC = {"/": ("index.html", "text/html"), "/index.html": ("index.html", "text/html"),
           "/dashboard.js": ("dashboard.js", "text/javascript"),
           "/dashboard.css": ("dashboard.css", "text/css")}
_BATCH_END = text_frame("batch")


class FrameSource(Protocol):
    """What a server serves: a live view or a replay."""

    def snapshot(self) -> list[Frame]:
        """The frames a page that connects now starts with."""

    def answer(self, request: dict) -> list[Frame]:
        """The frames that answer a page's request (a replay's step selection)."""

    def latest(self, kind: str) -> Frame | None:
        """The newest binary frame of ``kind`` (after :meth:`DashboardServer.touch`), or None."""


def check_port(port: int, name: str) -> None:
    """Raise ``ValueError`` naming ``name`` unless ``port`` can be served on 127.0.0.1 (0: any free).

    Raises
    ------
    ValueError
        On a port outside 0-65535 or one already in use.
    """
    if not 0 <= port <= 65535:
        raise ValueError(f"{name}: must be a port in 0-65535, got {port}")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server binds
        try:
            probe.bind((HOST, port))
        except OSError as error:
            raise ValueError(_port_error(name, port, error)) from None


def _port_error(name: str, port: int, error: OSError) -> str:
    if error.errno == errno.EADDRINUSE:
        return f"{name}: {HOST}:{port} is in use (another dashboard?): choose another port"
    return f"{name}: cannot serve on {HOST}:{port}: {error.strerror}"


class _Page:
    """One connected page: its queue of text frames and its newest binary frame of each kind."""

    def __init__(self) -> None:
        self.texts: deque[Frame] = deque()
        self.arrays: dict[str, Frame] = {}  # frames given (a replay's answers)
        self.touched: set[str] = set()  # kinds whose newest frame the source makes when sent
        self.credit = True  # the page has drawn the last batch
        self.wake = asyncio.Event()

    def put(self, frame: Frame) -> None:
        if frame.binary:
            self.arrays[frame.kind] = frame
        else:
            self.texts.append(frame)
        self.wake.set()


class DashboardServer:
    """Serve the page and push frames to every connected page.

    Parameters
    ----------
    port : int
        TCP port on 127.0.0.1 (0: any free port, see :attr:`port`).
    name : str
        How the port is named in an error (``port``, ``--port``).
    """

    def __init__(self, port: int = DEFAULT_PORT, name: str = "port") -> None:
        self._requested, self._name = port, name
        self._source: FrameSource | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Future | None = None
        self._pages: set[_Page] = set()
        self._touched: set[str] = set()  # kinds touched since the server's loop last looked
        self._touch_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self.port: int | None = None

    @property
    def url(self) -> str:
        """The page's address."""
        return f"http://{HOST}:{self.port}/"

    def start(self, source: FrameSource, timeout: float = 10.0) -> str:
        """Bind and serve ``source`` from a background thread; return the page's address.

        Raises
        ------
        ValueError
            When the port cannot be bound (in use), in one line naming it.
        """
        self._source = source
        started: dict = {}
        ready = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(started, ready), name="dashboard-server",
                                        daemon=True)
        self._thread.start()
        if not ready.wait(timeout):
            raise RuntimeError(f"dashboard server did not start within {timeout:.0f} s")
        if "error" in started:
            raise ValueError(_port_error(self._name, self._requested, started["error"]))
        return self.url

    def publish(self, frame: Frame) -> None:
        """Send ``frame`` to every connected page (from any thread)."""
        self._call(self._dispatch, frame)

    def _call(self, function, *args: object) -> None:
        """Run ``function(*args)`` in the server's loop (from any thread)."""
        loop = self._loop
        if loop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(function, *args)
            except RuntimeError:  # the loop closed in between: the server is stopping
                pass

    def touch(self, kind: str) -> None:
        """Tell every page that the source has a newer array of ``kind`` (from any thread; cheap:
        a burst of touches wakes the server once)."""
        with self._touch_lock:
            first = not self._touched
            self._touched.add(kind)
        if first:
            self._call(self._flush_touched)

    def close(self) -> None:
        """Stop serving (pages see the connection close) and join the thread."""
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(lambda: stop.done() or stop.set_result(None))
            except RuntimeError:
                pass
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    # -------------------------------------------------------------- the server thread
    def _run(self, started: dict, ready: threading.Event) -> None:
        asyncio.run(self._serve(started, ready))

    async def _serve(self, started: dict, ready: threading.Event) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = self._loop.create_future()
        try:
            server = await serve(self._connection, HOST, self._requested, process_request=self._http,
                                 max_size=2**16, compression=None)
        except OSError as error:
            started["error"] = error
            ready.set()
            return
        self.port = server.sockets[0].getsockname()[1]
        ready.set()
        async with server:
            await self._stop

    def _dispatch(self, frame: Frame) -> None:
        for page in self._pages:
            page.put(frame)

    def _flush_touched(self) -> None:
        with self._touch_lock:
            kinds, self._touched = self._touched, set()
        for page in self._pages:
            page.touched |= kinds
            page.wake.set()

    def _http(self, connection: ServerConnection, request: Request) -> Response | None:
        """Plain HTTP: the page's files; ``/ws``: on to the WebSocket handshake."""
        path = request.path.split("?")[0]
        if path == "/ws":
            return None
        if path not in _STATIC:
            return connection.respond(HTTPStatus.NOT_FOUND, "not found\n")
        name, content_type = _STATIC[path]
        body = files(__package__).joinpath("static", name).read_bytes()
        headers = Headers([("Content-Type", f"{content_type}; charset=utf-8"),
                           ("Content-Length", str(len(body))), ("Cache-Control", "no-store")])
        return Response(HTTPStatus.OK, "OK", headers, body)

    async def _connection(self, websocket: ServerConnection) -> None:
        page = _Page()
        for frame in self._source.snapshot():
            page.put(frame)
        self._pages.add(page)
        sender = asyncio.create_task(self._send(websocket, page))
        try:
            async for message in websocket:
                self._on_request(page, message)
        except ConnectionClosed:
            pass
        finally:
            self._pages.discard(page)
            sender.cancel()

    def _on_request(self, page: _Page, message: str | bytes) -> None:
        try:
            request = json.loads(message)
        except ValueError:
            return
        if not isinstance(request, dict):
            return
        if request.get("ack"):
            page.credit = True
            page.wake.set()
            return
        for frame in self._source.answer(request):
            page.put(frame)

    async def _send(self, websocket: ServerConnection, page: _Page) -> None:
        try:
            while True:
                await page.wake.wait()
                page.wake.clear()
                while page.texts:
                    await websocket.send(page.texts.popleft().wire)
                if page.credit and (page.arrays or page.touched):
                    made = [self._source.latest(kind) for kind in sorted(page.touched - page.arrays.keys())]
                    batch = [*page.arrays.values(), *(frame for frame in made if frame is not None)]
                    page.arrays.clear()
                    page.touched.clear()
                    if not batch:
                        continue
                    page.credit = False
                    for frame in batch:
                        await websocket.send(frame.wire)
                    await websocket.send(_BATCH_END.wire)
        except ConnectionClosed:
            pass


"""WebSocket sessions (``docs/protocol.md``, version 1): scene updates in, frames out.

A :class:`Session` says ``hello``, waits for ``ready`` and then:

- :meth:`Session.send_scene` sends a partial scene (merged on the server into the session's
  scene) and returns the scene version it makes;
- iterating over the session yields every frame as it comes: interactive (smaller, JPEG,
  while updates arrive, sized by the server's frame-time budget), refinement steps
  (``Frame.refining``, after ``hello`` and after the server's ``still_delay_ms``) and the
  still that ends them (full size, PNG; also on request);
- :meth:`Session.next_frame` waits for one frame, e.g. the first that shows a given version;
- :meth:`Session.still` asks for a full-quality still of the current scene and returns it.

An ``error`` message from the server is raised, as the class of its code, by the call that
receives it (the session stays open unless the server closes it). The client must keep taking
frames: the server renders nothing more for a session whose last frame was not read.
"""

from __future__ import annotations

import collections
import json
import struct
import time
from collections.abc import Iterator, Mapping
from typing import TYPE_CHECKING, Any

from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from .errors import MmviError, SessionClosed, error_for
from .frame import Frame
from .scene import merge
from .scene import validate as validate_scene

if TYPE_CHECKING:
    from .client import Client

__all__ = ["Session", "PROTOCOL_VERSION"]

#: The protocol version this client speaks.
PROTOCOL_VERSION = 1

#: Errors that answer a refused ``scene`` or ``resize`` (the scene version did not advance).
_REFUSALS = {"invalid", "frame_too_large", "bad_json", "bad_request", "message_too_large", "volume_not_found"}


def _upgrade_error(e: InvalidStatus) -> MmviError:
    status = e.response.status_code
    try:
        err = json.loads(e.response.body or b"")["error"]
        code, message = str(err["code"]), str(err["message"])
    except Exception:
        code = {401: "unauthorized", 403: "forbidden", 503: "overloaded"}.get(status, "bad_request")
        message = f"the server refused the WebSocket upgrade with HTTP {status}"
    retry = e.response.headers.get("Retry-After")
    return error_for(code, message, status=status, retry_after=float(retry) if retry and retry.isdigit() else None)


class Session:
    """A WebSocket session on one volume; make one with :meth:`Client.session`.

    Attributes (from the server's ``ready``):
        ready: the whole ``ready`` message (volume metadata with histograms, limits, ...).
        scene: the session's full scene as the client knows it (``ready.scene`` with every
            patch sent merged in).
        algorithm: the session's algorithm.
        size: the frame size ``(width, height)``.
        scene_seq: the newest scene version sent (``hello`` is 1); frames carry the version they
            show in ``frame.header["scene_seq"]``.
        last_stats: the newest ``stats`` message.
    """

    def __init__(
        self,
        client: Client,
        volume: str,
        *,
        size: tuple[int, int] = (512, 512),
        scene: Mapping[str, Any] | None = None,
        algorithm: str | None = None,
    ):
        self.client = client
        self.volume = volume
        self.size = (int(size[0]), int(size[1]))
        self.timeout = client.timeout
        self.ready: dict[str, Any] = {}
        self.scene: dict[str, Any] = {}
        self.algorithm: str | None = algorithm
        self.scene_seq = 0
        self.last_stats: dict[str, Any] | None = None
        self._frames: collections.deque[Frame] = collections.deque()
        self._recent: collections.OrderedDict[int, Frame] = collections.OrderedDict()
        self._stats: collections.OrderedDict[int, dict[str, Any]] = collections.OrderedDict()
        #: The newest scene version a frame has shown.
        self._confirmed = 0
        self._closed: SessionClosed | None = None
        url = client.url.replace("https://", "wss://", 1).replace("http://", "ws://", 1) + "/ws"
        headers = {"Authorization": f"Bearer {client.token}"} if client.token else None
        try:
            # Entered by hand (websockets wants a context manager); left in close().
            self._cm = connect(
                url,
                additional_headers=headers,
                open_timeout=self.timeout,
                max_size=1 << 28,
                compression=None,
            )
            self._ws = self._cm.__enter__()
        except InvalidStatus as e:
            # Refused before the upgrade (a wrong token, the session limit): the REST error.
            raise _upgrade_error(e) from None
        hello: dict[str, Any] = {
            "type": "hello",
            "protocol": PROTOCOL_VERSION,
            "volume": volume,
            "width": self.size[0],
            "height": self.size[1],
        }
        if client.token:
            hello["token"] = client.token
        if scene is not None:
            hello["scene"] = scene
        if algorithm is not None:
            hello["algorithm"] = algorithm
        try:
            self._send(hello)
            self._wait_ready()
        except BaseException:
            self.close()
            raise

    # -- context manager ------------------------------------------------------------------

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Closes the connection (1000)."""
        try:
            self._cm.__exit__(None, None, None)
        except Exception:
            pass
        if self._closed is None:
            self._closed = SessionClosed("the session was closed", close_code=1000)

    def __repr__(self) -> str:
        return f"<Session {self.ready.get('session')} {self.volume} {self.size[0]}x{self.size[1]} {self.algorithm}>"

    # -- sending --------------------------------------------------------------------------

    def _send(self, msg: dict[str, Any]) -> None:
        if self._closed is not None:
            raise self._closed
        try:
            self._ws.send(json.dumps(msg, allow_nan=False))
        except ConnectionClosed as e:
            raise self._closed_by(e) from None

    def send_scene(
        self, patch: Mapping[str, Any] | None = None, *, algorithm: str | None = None, validate: bool = True
    ) -> int:
        """Sends a partial scene (RFC 7386 merge patch; ``lights`` is always sent whole) and/or a
        new algorithm. Returns the scene version it makes: the first frame with
        ``header["scene_seq"]`` at least that shows it.

        The merged scene is checked here first, as the server checks it (``SceneError``, an
        ``Invalid``, raised before anything is sent; ``validate=False`` leaves that to the
        server). A patch the server refuses is raised, as ``Invalid`` with the server's
        message, by the next call that receives."""
        merged = merge(self.scene, dict(patch)) if patch is not None else self.scene
        if validate and patch is not None:
            names = [m["name"] for m in (self.ready.get("volume") or {}).get("modalities") or []]
            validate_scene(merged, names or None)
        msg: dict[str, Any] = {"type": "scene"}
        if patch is not None:
            msg["scene"] = dict(patch)
        if algorithm is not None:
            msg["algorithm"] = algorithm
        self._send(msg)
        self.scene = merged
        if algorithm is not None:
            self.algorithm = algorithm
        self.scene_seq += 1
        return self.scene_seq

    def resize(self, width: int, height: int) -> int:
        """New frame size; returns the scene version it makes."""
        self._send({"type": "resize", "width": int(width), "height": int(height)})
        self.size = (int(width), int(height))
        self.scene_seq += 1
        return self.scene_seq

    def still(self, timeout: float | None = None) -> Frame:
        """Asks for a full-quality still of the current scene and returns it (with its
        ``stats``). ``timeout`` defaults to the client's."""
        t = self.timeout if timeout is None else timeout
        self._send({"type": "still"})
        frame = self.next_frame(t, after=self.scene_seq, still=True)
        if frame.stats is None:
            self._wait_stats(frame, t)
        return frame

    # -- receiving ------------------------------------------------------------------------

    def __iter__(self) -> Iterator[Frame]:
        """Every frame as it comes, until the session is closed."""
        while True:
            try:
                yield self.next_frame(timeout=None)
            except SessionClosed:
                return

    def next_frame(
        self, timeout: float | None = -1.0, *, after: int | None = None, still: bool | None = None
    ) -> Frame:
        """The next frame (skipping those older than version ``after``, and with ``still``
        those that are not stills, or not interactive). ``timeout`` in seconds (default the
        client's, ``None`` = no limit); ``TimeoutError`` after it."""
        t = self.timeout if timeout is not None and timeout < 0 else timeout
        deadline = None if t is None else time.monotonic() + t
        while True:
            while self._frames:
                f = self._frames.popleft()
                if after is not None and int(f.header.get("scene_seq", 0)) < after:
                    continue
                if still is not None and f.still != still:
                    continue
                return f
            self._receive(deadline)

    def frames(self, n: int, timeout: float | None = -1.0) -> list[Frame]:
        """The next ``n`` frames."""
        return [self.next_frame(timeout) for _ in range(n)]

    def _wait_stats(self, frame: Frame, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        n = int(frame.header["frame"])
        while frame.stats is None:
            if n in self._stats:
                frame.stats = self._stats[n].get("renderer")
                return
            self._receive(deadline)

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.timeout
        while not self.ready:
            self._receive(deadline)

    def _closed_by(self, e: ConnectionClosed) -> SessionClosed:
        rcvd = e.rcvd
        code = rcvd.code if rcvd is not None else None
        reason = rcvd.reason if rcvd is not None else ""
        self._closed = SessionClosed(
            f"the server closed the session ({code}{': ' + reason if reason else ''})", close_code=code
        )
        return self._closed

    def _receive(self, deadline: float | None) -> None:
        """Receives one message and handles it; raises server errors and ``TimeoutError``."""
        if self._closed is not None:
            raise self._closed
        left = None if deadline is None else max(0.0, deadline - time.monotonic())
        try:
            msg = self._ws.recv(timeout=left)
        except TimeoutError:
            raise TimeoutError(f"no message from the server within {left:.1f} s") from None
        except ConnectionClosed as e:
            raise self._closed_by(e) from None
        if isinstance(msg, bytes):
            self._on_frame(msg)
            return
        try:
            m = json.loads(msg)
        except json.JSONDecodeError:
            raise MmviError(f"the server sent a text message that is not JSON: {msg[:100]!r}", code="client") from None
        kind = m.get("type")
        if kind == "ready":
            self.ready = m
            self.scene = dict(m.get("scene") or {})
            self.algorithm = m.get("algorithm")
            self.size = (int(m.get("width", self.size[0])), int(m.get("height", self.size[1])))
            self.scene_seq = 1
        elif kind == "stats":
            self.last_stats = m
            n = int(m.get("frame", -1))
            f = self._recent.get(n)
            if f is not None:
                f.stats = m.get("renderer")
            else:
                self._stats[n] = m
                while len(self._stats) > 16:
                    self._stats.popitem(last=False)
        elif kind == "error":
            code, message = str(m.get("code")), str(m.get("message"))
            if code in _REFUSALS and self.scene_seq > self._confirmed:
                # An update no frame has shown yet was refused: the version did not advance.
                self.scene_seq -= 1
            raise error_for(code, message)
        # Other types: fields and messages are only ever added within a version; ignore.

    def _on_frame(self, msg: bytes) -> None:
        if len(msg) < 4:
            raise MmviError("the server sent a frame shorter than its header length", code="client")
        (n,) = struct.unpack_from("<I", msg, 0)
        if 4 + n > len(msg):
            raise MmviError(f"the server sent a frame whose header ({n} bytes) is longer than it", code="client")
        header = json.loads(msg[4 : 4 + n])
        frame = Frame(bytes(msg[4 + n :]), str(header.get("format", "png")), header)
        self._confirmed = max(self._confirmed, int(header.get("scene_seq", 0)))
        number = int(header.get("frame", -1))
        if number in self._stats:
            frame.stats = self._stats.pop(number).get("renderer")
        self._recent[number] = frame
        while len(self._recent) > 16:
            self._recent.popitem(last=False)
        self._frames.append(frame)

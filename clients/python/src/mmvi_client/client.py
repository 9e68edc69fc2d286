"""The REST client: health, volumes, renders, uploads and jobs (``docs/api.md``)."""

from __future__ import annotations

import json
import os
import secrets
import time
import urllib.parse
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Union

import httpx

from .errors import JobCancelled, JobFailed, MmviError, error_for
from .frame import Frame
from .progress import ProgressArg, make_progress

if TYPE_CHECKING:
    from .session import Session

__all__ = ["Client", "Job", "FileArg"]

#: Files to upload: paths (the file name is the part's name), or a mapping of plain file
#: names to paths or bytes.
FileArg = Union[
    Iterable[Union[str, "os.PathLike[str]"]],
    Mapping[str, Union[str, "os.PathLike[str]", bytes]],
]

_CHUNK = 1 << 20


def _raise_for(resp: httpx.Response) -> None:
    """Raises the exception of the server's error code for a non-2xx answer."""
    if resp.is_success:
        return
    try:
        resp.read()
        body = resp.json()
        err = body["error"]
        code, message = str(err["code"]), str(err["message"])
    except Exception:
        code = {401: "unauthorized", 403: "forbidden", 404: "not_found", 413: "payload_too_large"}.get(
            resp.status_code, "internal" if resp.status_code >= 500 else "bad_request"
        )
        message = f"HTTP {resp.status_code}: {resp.text[:200]}"
    retry = resp.headers.get("retry-after")
    try:
        retry_after = float(retry) if retry is not None else None
    except ValueError:
        retry_after = None
    raise error_for(code, message, status=resp.status_code, retry_after=retry_after)


class Client:
    """A client of one mmvi server.

    ``url`` is the server's base URL; ``token`` its bearer token (``None`` for a server without a
    tokens file); ``timeout`` the seconds one HTTP request may take. Use it as a context manager,
    or call :meth:`close`, to release its connections.

    Every method raises the :mod:`mmvi_client.errors` class of the server's error code
    (``VolumeNotFound``, ``Unauthorized``, ``FrameTooLarge``, ...) with the server's message, and
    ``httpx`` errors when the server cannot be reached.
    """

    def __init__(self, url: str = "http://127.0.0.1:8080", token: str | None = None, timeout: float = 60):
        self.url = url.rstrip("/")
        self.token = token
        self.timeout = timeout
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Client({self.url!r})"

    # -- plain requests -------------------------------------------------------------------

    def _json(self, method: str, path: str, **kw: Any) -> Any:
        resp = self._http.request(method, path, **kw)
        _raise_for(resp)
        return resp.json()

    def health(self) -> dict[str, Any]:
        """``GET /api/health``: status, version, renderer, algorithms, sessions, ..."""
        resp = self._http.get("/api/health")
        if resp.status_code == 503:
            body = resp.json()
            if "status" in body:  # shutting down: the probe's answer, not an error
                return dict(body)
        _raise_for(resp)
        return dict(resp.json())

    def volumes(self) -> list[dict[str, Any]]:
        """``GET /api/volumes``: the volumes this token may see (``id``, ``source``, ``loaded``,
        ``modalities``, ...)."""
        return list(self._json("GET", "/api/volumes")["volumes"])

    def volume(self, id: str) -> dict[str, Any]:
        """``GET /api/volumes/{id}``: the volume's metadata, loading it if needed: reference grid,
        ``modalities`` (each with ``window``, ``value_range``, ``histogram``), ``clusters``,
        ``default_scene``, ``algorithms``."""
        return dict(self._json("GET", f"/api/volumes/{_quote(id)}"))

    def delete_volume(self, id: str) -> dict[str, Any]:
        """``DELETE /api/volumes/{id}`` (admin): removes a data-directory volume."""
        return dict(self._json("DELETE", f"/api/volumes/{_quote(id)}"))

    def metrics(self) -> str:
        """``GET /metrics``: the Prometheus text."""
        resp = self._http.get("/metrics")
        _raise_for(resp)
        return resp.text

    # -- renders --------------------------------------------------------------------------

    def render(
        self,
        volume: str,
        scene: Mapping[str, Any] | None = None,
        *,
        algorithm: str | None = None,
        size: tuple[int, int] = (512, 512),
        format: str = "png",
        quality: int | None = None,
    ) -> Frame:
        """``POST /api/render``: one image of ``volume``.

        ``scene`` is a partial scene merged into the volume's default scene (``None`` = the
        default scene); ``algorithm`` one of ``health()["algorithms"]`` (``None`` = the
        server's default, ``deferred``); ``size`` is ``(width, height)``; ``format`` ``"png"``
        (lossless) or ``"jpeg"`` with ``quality`` 1-100."""
        body: dict[str, Any] = {"volume": volume, "width": size[0], "height": size[1], "format": format}
        if scene is not None:
            body["scene"] = scene
        if algorithm is not None:
            body["algorithm"] = algorithm
        if quality is not None:
            body["quality"] = quality
        resp = self._http.post(
            "/api/render",
            content=json.dumps(body, allow_nan=False).encode(),
            headers={"Content-Type": "application/json"},
        )
        _raise_for(resp)
        h = resp.headers
        fmt = "jpeg" if h.get("content-type", "").startswith("image/jpeg") else "png"
        header: dict[str, Any] = {
            "algorithm": h.get("x-mmvi-algorithm"),
            "width": size[0],
            "height": size[1],
            "format": fmt,
            "still": True,
        }
        for name in ("render_ms", "encode_ms", "queue_ms"):
            v = h.get("x-mmvi-" + name.replace("_", "-"))
            if v is not None:
                header[name] = float(v)
        stats = h.get("x-mmvi-stats")
        return Frame(resp.content, fmt, header, json.loads(stats) if stats else None)

    def session(
        self,
        volume: str,
        size: tuple[int, int] = (512, 512),
        *,
        scene: Mapping[str, Any] | None = None,
        algorithm: str | None = None,
    ) -> Session:
        """A WebSocket session on ``volume`` (``docs/protocol.md``); see :class:`Session`. Use it
        as a context manager: ``with client.session("demo", size=(256, 256)) as s: ...``"""
        from .session import Session

        return Session(self, volume, size=size, scene=scene, algorithm=algorithm)

    # -- uploads and jobs -----------------------------------------------------------------

    def upload(
        self,
        id: str,
        files: FileArg,
        *,
        manifest: str | os.PathLike[str] | None = None,
        clusters: int | None = None,
        progress: ProgressArg = True,
    ) -> Job:
        """``POST /api/volumes`` (editor): uploads ``files`` as the new volume ``id`` and starts
        the job that transforms them; returns the :class:`Job` (call :meth:`Job.wait`).

        ``files`` are paths (each part named after its file), or a mapping of plain file names
        to paths or bytes. ``manifest`` is a TOML manifest naming the files by those names: a
        path (``os.PathLike``, or a string naming an existing file) or the TOML text itself;
        without one each file is one modality. ``clusters`` is K of the transform.

        ``progress``: ``True`` shows a bar (tqdm when installed, else lines on stderr) over the
        bytes sent, then the job's stages while waiting; ``False`` none; a callable is called
        as ``progress(phase, done, total, desc)``."""
        parts = _upload_parts(id, files, manifest, clusters)
        boundary = "mmvi-" + secrets.token_hex(16)
        body = _Multipart(parts, boundary)
        bar = make_progress(progress, "upload", body.length, f"uploading {id}")
        body.on_progress = lambda sent: bar.update_to(sent, body.length, f"uploading {id}")
        try:
            resp = self._http.post(
                "/api/volumes",
                content=iter(body),
                headers={
                    "Content-Type": f"multipart/form-data; boundary={boundary}",
                    "Content-Length": str(body.length),
                },
                timeout=httpx.Timeout(self.timeout, write=None, read=max(self.timeout, 600)),
            )
        finally:
            bar.close()
        _raise_for(resp)
        return Job(self, resp.json()["job"], progress=progress)

    def job(self, id: str) -> Job:
        """``GET /api/jobs/{id}``: a job by its id (the owner's or, for admins, any)."""
        return Job(self, self._json("GET", f"/api/jobs/{_quote(id)}"), progress=False)


def _quote(s: str) -> str:
    """A path segment, percent-encoded (an id never becomes a second segment)."""
    return urllib.parse.quote(s, safe="")


class Job:
    """An upload job (``GET /api/jobs/{id}``). ``state`` is ``queued``, ``running``,
    ``succeeded``, ``failed`` or ``cancelled``; ``info`` the job's last known JSON."""

    def __init__(self, client: Client, info: dict[str, Any], *, progress: ProgressArg = False):
        self.client = client
        self.info = dict(info)
        self.id: str = self.info["id"]
        self.volume_id: str = self.info.get("volume", "")
        self._progress = progress

    def __repr__(self) -> str:
        return f"<Job {self.id} {self.volume_id} {self.info.get('state')} {self.info.get('stage')}>"

    def refresh(self) -> dict[str, Any]:
        """Asks the server for the job's status; returns it."""
        self.info = dict(self.client._json("GET", f"/api/jobs/{_quote(self.id)}"))
        return self.info

    @property
    def state(self) -> str:
        """The job's state, as the server has it now."""
        return str(self.refresh()["state"])

    @property
    def stage(self) -> str:
        return str(self.info.get("stage"))

    @property
    def done(self) -> bool:
        """True once the job has finished (in any way), as last seen."""
        return self.info.get("state") in ("succeeded", "failed", "cancelled")

    def cancel(self) -> dict[str, Any]:
        """``DELETE /api/jobs/{id}``: cancels the job (between stages; a finished job stays)."""
        self.info = dict(self.client._json("DELETE", f"/api/jobs/{_quote(self.id)}"))
        return self.info

    def wait(self, timeout: float | None = None, *, poll_secs: float = 0.25) -> Job:
        """Waits until the job finishes; returns the job when it ``succeeded``, raises
        :class:`JobFailed` (with the job's ``error``) or :class:`JobCancelled` otherwise, and
        ``TimeoutError`` after ``timeout`` seconds (the job goes on). Shows the stages when the
        upload asked for progress."""
        deadline = None if timeout is None else time.monotonic() + timeout
        bar = make_progress(self._progress, "job", 1.0, f"{self.volume_id}: {self.info.get('stage')}")
        try:
            while True:
                info = self.refresh()
                bar.update_to(float(info.get("progress") or 0.0), 1.0, f"{self.volume_id}: {info.get('stage')}")
                state = info.get("state")
                if state == "succeeded":
                    bar.update_to(1.0, 1.0, f"{self.volume_id}: done")
                    return self
                if state == "failed":
                    raise JobFailed(str(info.get("error") or "the job failed"), job=info)
                if state == "cancelled":
                    raise JobCancelled(f"job {self.id} was cancelled", job=info)
                if deadline is not None and time.monotonic() >= deadline:
                    raise TimeoutError(f"job {self.id} still {state} ({info.get('stage')}) after {timeout} s")
                time.sleep(poll_secs)
        finally:
            bar.close()


# -- multipart/form-data, streamed with a known length ------------------------------------


class _Part:
    def __init__(self, name: str, *, filename: str | None = None, data: bytes | None = None, path: Path | None = None):
        self.name, self.filename, self.data, self.path = name, filename, data, path
        disp = f'form-data; name="{name}"'
        if filename is not None:
            disp += f'; filename="{filename}"'
        ctype = "\r\nContent-Type: application/octet-stream" if filename is not None else ""
        self.head = f"Content-Disposition: {disp}{ctype}\r\n\r\n".encode()
        self.size = len(data) if data is not None else (path.stat().st_size if path else 0)


def _plain_name(name: str) -> str:
    if not name or "/" in name or "\\" in name or name.startswith(".") or '"' in name or "\r" in name or "\n" in name:
        raise ValueError(f"upload: `{name}` is not a plain file name (no folders, not hidden)")
    return name


def _upload_parts(
    id: str, files: FileArg, manifest: str | os.PathLike[str] | None, clusters: int | None
) -> list[_Part]:
    parts = [_Part("id", data=id.encode())]
    if manifest is not None:
        if isinstance(manifest, os.PathLike) or ("\n" not in manifest and os.path.isfile(manifest)):
            text = Path(manifest).read_bytes()
        else:
            text = str(manifest).encode()
        parts.append(_Part("manifest", data=text))
    if clusters is not None:
        parts.append(_Part("clusters", data=str(int(clusters)).encode()))
    items: list[tuple[str, str | os.PathLike[str] | bytes]]
    if isinstance(files, Mapping):
        items = list(files.items())
    else:
        items = [(Path(f).name, f) for f in files]
    if not items:
        raise ValueError("upload: no files")
    for name, src in items:
        name = _plain_name(name)
        if isinstance(src, (bytes, bytearray)):
            parts.append(_Part("file", filename=name, data=bytes(src)))
        else:
            p = Path(src)
            if not p.is_file():
                raise FileNotFoundError(f"upload: {p} is not a file")
            parts.append(_Part("file", filename=name, path=p))
    return parts


class _Multipart:
    """The body of a multipart form as chunks, with its length known up front and a callback
    with the bytes sent so far."""

    def __init__(self, parts: list[_Part], boundary: str):
        self.parts = parts
        self.sep = f"--{boundary}\r\n".encode()
        self.end = f"--{boundary}--\r\n".encode()
        self.length = sum(len(self.sep) + len(p.head) + p.size + 2 for p in parts) + len(self.end)
        self.on_progress: Callable[[int], None] = lambda sent: None

    def __iter__(self) -> Iterator[bytes]:
        sent = 0

        def emit(b: bytes) -> bytes:
            nonlocal sent
            sent += len(b)
            self.on_progress(sent)
            return b

        for p in self.parts:
            yield emit(self.sep + p.head)
            if p.data is not None:
                yield emit(p.data)
            elif p.path is not None:
                with open(p.path, "rb") as f:
                    n = 0
                    while chunk := f.read(_CHUNK):
                        n += len(chunk)
                        if n > p.size:
                            raise MmviError(f"upload: {p.path} grew while it was being sent", code="client")
                        yield emit(chunk)
                    if n != p.size:
                        raise MmviError(f"upload: {p.path} shrank while it was being sent", code="client")
            yield emit(b"\r\n")
        yield emit(self.end)

"""Exceptions: one class per error code of the mmvi server.

The server answers every REST error as ``{"error": {"code": ..., "message": ...}}`` and the
WebSocket protocol sends ``{"type": "error", "code": ..., "message": ...}`` with the same codes
(``docs/api.md``, ``docs/protocol.md``). :func:`error_for` turns either into an instance of the
class registered for its code, carrying the server's message unchanged; a code this client does
not know yet becomes a plain :class:`MmviError` with that code.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "MmviError",
    "BadRequest",
    "Invalid",
    "FrameTooLarge",
    "PayloadTooLarge",
    "Unauthorized",
    "Forbidden",
    "NotFound",
    "VolumeNotFound",
    "JobNotFound",
    "Conflict",
    "Overloaded",
    "Timeout",
    "Unavailable",
    "RenderFailed",
    "Internal",
    "BadJson",
    "UnknownType",
    "HelloRequired",
    "MessageTooLarge",
    "RateLimited",
    "QuotaError",
    "UnsupportedProtocol",
    "HelloTimeout",
    "UnexpectedBinary",
    "SessionClosed",
    "JobFailed",
    "JobCancelled",
    "ERROR_CLASSES",
    "error_for",
]


class MmviError(Exception):
    """An error answered by the server (or, for the subclasses at the end, a job's outcome).

    Attributes:
        code: the server's machine-readable code, e.g. ``"volume_not_found"``.
        message: the server's message, unchanged.
        status: the HTTP status of a REST answer; ``None`` for WebSocket errors.
        retry_after: seconds from a ``Retry-After`` header, when the server sent one.
    """

    code: str = "error"

    def __init__(
        self,
        message: str,
        *,
        code: str | None = None,
        status: int | None = None,
        retry_after: float | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        if code is not None:
            self.code = code
        self.status = status
        self.retry_after = retry_after

    def __str__(self) -> str:
        return f"{self.code}: {self.message}"


class BadRequest(MmviError):
    """``bad_request``: malformed JSON or form, wrong method, not a protocol message."""

    code = "bad_request"


class Invalid(MmviError):
    """``invalid``: a field missing, of the wrong type or out of range (the message names it)."""

    code = "invalid"


class FrameTooLarge(MmviError):
    """``frame_too_large``: a frame size beyond the server's ``max_frame_edge``."""

    code = "frame_too_large"


class PayloadTooLarge(MmviError):
    """``payload_too_large``: a request body or upload beyond the server's limit."""

    code = "payload_too_large"


class Unauthorized(MmviError):
    """``unauthorized``: no token or a wrong one."""

    code = "unauthorized"


class Forbidden(MmviError):
    """``forbidden``: the token's role may not do this."""

    code = "forbidden"


class NotFound(MmviError):
    """``not_found``: no such path or object."""

    code = "not_found"


class VolumeNotFound(NotFound):
    """``volume_not_found``: no such volume, or not one the token may see."""

    code = "volume_not_found"


class JobNotFound(NotFound):
    """``job_not_found``: no such job, or not one the token may see."""

    code = "job_not_found"


class Conflict(MmviError):
    """``conflict``: the volume id exists or is being uploaded."""

    code = "conflict"


class Overloaded(MmviError):
    """``overloaded``: the render queue is full or the session limit reached; retry later."""

    code = "overloaded"


class Timeout(MmviError):
    """``timeout``: the request took longer than the server's ``request_timeout_secs``."""

    code = "timeout"


class Unavailable(MmviError):
    """``unavailable``: no data directory for uploads, shutting down, a volume that cannot load."""

    code = "unavailable"


class RenderFailed(MmviError):
    """``render_failed``: the renderer failed on a valid scene."""

    code = "render_failed"


class Internal(MmviError):
    """``internal``: a server bug."""

    code = "internal"


class BadJson(MmviError):
    """``bad_json`` (WebSocket): a message that is not JSON."""

    code = "bad_json"


class UnknownType(MmviError):
    """``unknown_type`` (WebSocket): a message ``type`` the server does not know."""

    code = "unknown_type"


class HelloRequired(MmviError):
    """``hello_required`` (WebSocket): ``scene``, ``resize`` or ``still`` before ``hello``."""

    code = "hello_required"


class MessageTooLarge(MmviError):
    """``message_too_large`` (WebSocket): a message over ``limits.max_message_bytes``."""

    code = "message_too_large"


class RateLimited(MmviError):
    """``rate_limited`` (WebSocket): more messages per second than the server allows."""

    code = "rate_limited"


class QuotaError(RateLimited):
    """``quota``: the token's frame quota per minute has no room for this frame.

    REST renders get it with status 429 and ``retry_after`` (seconds until the server's sliding
    minute has room); in a session, frames pause until then. A :class:`RateLimited`, so code
    that backs off on rate limits handles both.
    """

    code = "quota"


class UnsupportedProtocol(MmviError):
    """``unsupported_protocol`` (WebSocket): the server does not speak this protocol version."""

    code = "unsupported_protocol"


class HelloTimeout(MmviError):
    """``hello_timeout`` (WebSocket): no ``hello`` in time."""

    code = "hello_timeout"


class UnexpectedBinary(MmviError):
    """``unexpected_binary`` (WebSocket): a binary message from the client."""

    code = "unexpected_binary"


class SessionClosed(MmviError):
    """The WebSocket session was closed (by the server, e.g. 1001 on shutdown, or by us)."""

    code = "session_closed"

    def __init__(self, message: str, *, close_code: int | None = None) -> None:
        super().__init__(message)
        self.close_code = close_code


class JobFailed(MmviError):
    """An upload job ended ``failed``; ``message`` is the job's ``error`` (file and cause)."""

    code = "job_failed"

    def __init__(self, message: str, *, job: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.job = job or {}


class JobCancelled(MmviError):
    """An upload job ended ``cancelled``."""

    code = "job_cancelled"

    def __init__(self, message: str, *, job: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.job = job or {}


#: The exception class of each server error code.
ERROR_CLASSES: dict[str, type[MmviError]] = {
    cls.code: cls
    for cls in (
        BadRequest,
        Invalid,
        FrameTooLarge,
        PayloadTooLarge,
        Unauthorized,
        Forbidden,
        NotFound,
        VolumeNotFound,
        JobNotFound,
        Conflict,
        Overloaded,
        Timeout,
        Unavailable,
        RenderFailed,
        Internal,
        BadJson,
        UnknownType,
        HelloRequired,
        MessageTooLarge,
        RateLimited,
        QuotaError,
        UnsupportedProtocol,
        HelloTimeout,
        UnexpectedBinary,
    )
}


def error_for(
    code: str,
    message: str,
    *,
    status: int | None = None,
    retry_after: float | None = None,
) -> MmviError:
    """The exception for a server error ``code`` with the server's ``message``."""
    cls = ERROR_CLASSES.get(code)
    if cls is None:
        return MmviError(message, code=code, status=status, retry_after=retry_after)
    return cls(message, status=status, retry_after=retry_after)

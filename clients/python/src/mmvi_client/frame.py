"""A rendered image: the encoded bytes as the server sent them, decoded on demand."""

from __future__ import annotations

import io
import os
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

__all__ = ["Frame"]


class Frame:
    """One image from ``POST /api/render`` or a WebSocket session.

    Attributes:
        data: the encoded image (PNG or JPEG) exactly as the server sent it.
        format: ``"png"`` or ``"jpeg"``.
        header: for REST renders ``algorithm``, ``width``, ``height``, ``format``,
            ``render_ms``, ``encode_ms``, ``queue_ms`` (from the ``x-mmvi-*`` headers); for session
            frames the frame's JSON header (``frame``, ``still``, ``scene_seq``, ... see
            ``docs/protocol.md``).
        stats: the renderer's counters (``x-mmvi-stats``, or the ``renderer`` object of the
            session's ``stats`` message for this frame; ``None`` until one arrives).
    """

    def __init__(self, data: bytes, format: str, header: dict[str, Any], stats: dict[str, Any] | None = None):
        self.data = data
        self.format = format
        self.header = header
        self.stats = stats

    @cached_property
    def image(self) -> Image.Image:
        """The decoded image (PIL, RGBA for PNG, RGB for JPEG)."""
        img = Image.open(io.BytesIO(self.data))
        img.load()
        return img

    def array(self) -> np.ndarray:
        """The pixels as a numpy ``H×W×4`` ``uint8`` array (sRGB, alpha 255)."""
        return np.asarray(self.image.convert("RGBA"), dtype=np.uint8)

    @property
    def width(self) -> int:
        return int(self.header.get("width") or self.image.width)

    @property
    def height(self) -> int:
        return int(self.header.get("height") or self.image.height)

    @property
    def still(self) -> bool:
        """True for REST renders and session stills (full quality), False for interactive frames."""
        return bool(self.header.get("still", True))

    @property
    def refining(self) -> bool:
        """True for a session's refinement step after the user stopped (finer frames follow,
        ending with the still)."""
        return bool(self.header.get("refining", False))

    @property
    def quality(self) -> dict[str, Any] | None:
        """The frame's quality level (``level``, ``levels``, ``scale``, ``step_voxels``, ...;
        docs/protocol.md, "Quality levels"), or None for REST renders."""
        q = self.header.get("quality")
        return q if isinstance(q, dict) else None

    def save(self, path: str | os.PathLike[str]) -> None:
        """Writes the encoded bytes unchanged, all or nothing (temporary file, sync, rename)."""
        from .scene import write_atomic

        write_atomic(Path(path), self.data)

    def _repr_png_(self) -> bytes:
        """Jupyter shows a frame as its image."""
        if self.format == "png":
            return self.data
        buf = io.BytesIO()
        self.image.save(buf, format="PNG")
        return buf.getvalue()

    def __repr__(self) -> str:
        extra = ""
        if "frame" in self.header:
            extra = f" frame={self.header['frame']} still={self.still} scene_seq={self.header.get('scene_seq')}"
        algo = self.header.get("algorithm")
        return f"<Frame {self.width}x{self.height} {self.format} {algo}{extra} {len(self.data)} bytes>"

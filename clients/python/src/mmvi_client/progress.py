"""Progress reporting for uploads and jobs: tqdm when it is installed, else plain lines on
stderr, or a callable the caller gives."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any, Protocol, Union

__all__ = ["Progress", "ProgressArg", "make_progress"]


class Progress(Protocol):
    def update_to(self, done: float, total: float, desc: str) -> None: ...

    def close(self) -> None: ...


#: ``True`` (a bar), ``False``/``None`` (nothing), or ``callback(phase, done, total, desc)``
#: where ``phase`` is ``"upload"`` (bytes) or ``"job"`` (progress 0..1 with the stage).
ProgressArg = Union[bool, None, Callable[[str, float, float, str], Any]]


class _Silent:
    def update_to(self, done: float, total: float, desc: str) -> None:
        pass

    def close(self) -> None:
        pass


class _Callback:
    def __init__(self, phase: str, fn: Callable[[str, float, float, str], Any]):
        self.phase, self.fn = phase, fn

    def update_to(self, done: float, total: float, desc: str) -> None:
        self.fn(self.phase, done, total, desc)

    def close(self) -> None:
        pass


class _Tqdm:
    def __init__(self, phase: str, total: float, desc: str):
        from tqdm.auto import tqdm

        if phase == "upload":
            self.bar = tqdm(total=total, desc=desc, unit="B", unit_scale=True, unit_divisor=1024)
        else:
            self.bar = tqdm(total=100, desc=desc, unit="%", bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}")
        self.phase = phase
        self.desc = desc

    def update_to(self, done: float, total: float, desc: str) -> None:
        n = done if self.phase == "upload" else round(100 * done / total if total else 0)
        if desc != self.desc:
            self.desc = desc
            self.bar.set_description_str(desc, refresh=False)
        self.bar.update(n - self.bar.n)

    def close(self) -> None:
        self.bar.close()


class _Lines:
    """Without tqdm: a line on stderr at every tenth of the way and at every new stage."""

    def __init__(self, phase: str):
        self.phase = phase
        self.last: tuple[int, str] | None = None

    def update_to(self, done: float, total: float, desc: str) -> None:
        tenth = int(10 * done / total) if total else 0
        if (tenth, desc) != self.last:
            self.last = (tenth, desc)
            if self.phase == "upload":
                print(f"{desc}: {done / 2**20:.1f} of {total / 2**20:.1f} MiB", file=sys.stderr)
            else:
                print(f"{desc}: {100 * done / (total or 1):.0f}%", file=sys.stderr)

    def close(self) -> None:
        pass


def make_progress(arg: ProgressArg, phase: str, total: float, desc: str) -> Progress:
    """The progress reporter that ``arg`` asks for."""
    if callable(arg) and not isinstance(arg, bool):
        return _Callback(phase, arg)
    if not arg:
        return _Silent()
    try:
        return _Tqdm(phase, total, desc)
    except ImportError:
        return _Lines(phase)

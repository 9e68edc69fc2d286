"""Fixtures: a real ``mmvi serve --demo`` per test session (no mocks), started on a free
loopback port with its own data directory.

The binary is ``$MMVI_BIN``, else ``<repo>/target/debug/mmvi`` (``run-tests`` builds it when
missing). The renderer is lavapipe unless ``MMVI_ADAPTER`` says otherwise. Test data (the
Colin27 trio) comes from ``$MMVI_TEST_DATA``, else ``<repo>/.cache/test-data`` (filled by
``scripts/fetch-test-data``), else the read-only data mirror beside the repository.
"""

from __future__ import annotations

import os
import queue
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from mmvi_client import Client

REPO = Path(__file__).resolve().parents[3]
DEMO_SIZE = 32
#: Generous: the first start on a loaded machine transforms the demo and opens the adapter.
START_TIMEOUT_SECS = 300


def mmvi_bin() -> Path:
    p = Path(os.environ.get("MMVI_BIN") or REPO / "target" / "debug" / "mmvi")
    if not p.is_file():
        pytest.fail(f"no mmvi binary at {p}: run `cargo build --bin mmvi` or set MMVI_BIN")
    return p


def find_test_data() -> Path:
    """Where the real test volumes are (the rule of the repository's tests)."""
    env = os.environ.get("MMVI_TEST_DATA")
    candidates = [Path(env)] if env else [REPO / ".cache" / "test-data", REPO.parent / "shared" / "data"]
    for c in candidates:
        if (c / "ch2.nii.gz").is_file():
            return c
    pytest.fail(
        "no test data (ch2.nii.gz) in " + ", ".join(map(str, candidates)) + ": run scripts/fetch-test-data"
    )


class Server:
    """A running ``mmvi serve``: its ``url``, ``data_dir`` and the log it wrote."""

    def __init__(self, args: list[str], data_dir: Path, log: Path, env: dict[str, str] | None = None):
        self.data_dir = data_dir
        self.log = log
        full_env = {**os.environ, "MMVI_ADAPTER": os.environ.get("MMVI_ADAPTER", "llvmpipe"), **(env or {})}
        full_env.setdefault("RUST_LOG", "info,tower_http=warn")
        # A loaded CPU renderer compiles its pipelines slowly on the first frame: no request
        # timeouts in tests (the suite's own timeouts are generous too).
        full_env.setdefault("MMVI_REQUEST_TIMEOUT_SECS", "1800")
        cmd = [str(mmvi_bin()), "serve", "--listen", "127.0.0.1:0", "--data-dir", str(data_dir), *args]
        self._log_file = open(log, "wb")
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=self._log_file, stdin=subprocess.DEVNULL, env=full_env
        )
        lines: queue.Queue[str | None] = queue.Queue()

        def read() -> None:
            assert self.proc.stdout is not None
            for raw in self.proc.stdout:
                lines.put(raw.decode(errors="replace"))
            lines.put(None)

        threading.Thread(target=read, daemon=True).start()
        while True:
            try:
                line = lines.get(timeout=START_TIMEOUT_SECS)
            except queue.Empty:
                self.stop()
                pytest.fail(f"mmvi serve did not report its address within {START_TIMEOUT_SECS} s; log: {log}")
            if line is None:
                self.stop()
                pytest.fail(f"mmvi serve exited ({self.proc.returncode}):\n{log.read_text(errors='replace')[-3000:]}")
            if "listening on " in line:
                self.url = line.split("listening on ", 1)[1].strip()
                break

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log_file.close()


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """``mmvi serve --demo --demo-size 32`` with an empty data directory (uploads allowed)."""
    root = tmp_path_factory.mktemp("server")
    (root / "data").mkdir()
    s = Server(["--demo", "--demo-size", str(DEMO_SIZE), "--still-delay-ms", "100"], root / "data", root / "serve.log")
    yield s
    s.stop()


TOKENS = {"viewer": "viewer-token-0123456789", "editor": "editor-token-0123456789", "admin": "admin-token-0123456789"}
#: A viewer whose frame quota (1 per minute, in frame-cost units) no frame fits.
QUOTA_TOKEN = "quota-token-0123456789"


@pytest.fixture(scope="session")
def secured(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """A second server with a tokens file (viewer, editor, admin, and a viewer with a frame quota
    no frame fits) and a 4 KiB upload limit."""
    root = tmp_path_factory.mktemp("secured")
    (root / "data").mkdir()
    tokens = root / "tokens.toml"
    tokens.write_text(
        "".join(f'[[tokens]]\nname = "{r}"\ntoken = "{t}"\nrole = "{r}"\n\n' for r, t in TOKENS.items())
        + f'[[tokens]]\nname = "quota"\ntoken = "{QUOTA_TOKEN}"\nrole = "viewer"\nframe_quota_per_minute = 1\n'
    )
    os.chmod(tokens, 0o600)
    s = Server(
        ["--demo", "--demo-size", str(DEMO_SIZE), "--tokens", str(tokens)],
        root / "data",
        root / "serve.log",
        env={"MMVI_MAX_UPLOAD_BYTES": "4096"},
    )
    yield s
    s.stop()


@pytest.fixture()
def client(server: Server) -> Iterator[Client]:
    with Client(server.url, timeout=900) as c:
        yield c

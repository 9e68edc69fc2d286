"""The must-show script (examples/must_show.py), run as a user runs it, against the test
server: two lights to an array equal to the REST PNG, the Colin27 trio uploaded with progress
and rendered, 10 frames from a session while a light turns."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from conftest import find_test_data

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "must_show.py"


def test_must_show(server, tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, str(SCRIPT), "--url", server.url, "--data", str(find_test_data()), "--out", str(out),
         "--size", "64", "--clusters", "512"],
        capture_output=True,
        text=True,
        timeout=1800,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert r.returncode == 0, r.stdout + r.stderr
    print(r.stdout)  # the script's report (pytest -s shows it)
    lines = [line for line in r.stdout.splitlines() if line[:2] in ("1.", "2.", "3.")]
    assert len(lines) == 3, r.stdout
    assert "byte for byte" in lines[0]
    assert "uploading colin27" in r.stderr, "a progress bar over the bytes sent"
    assert len(list(out.glob("turn-0*"))) == 10
    assert (out / "colin27.png").is_file()

"""The ``mmvi-client`` console script against a real server."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

from PIL import Image

from mmvi_client import Scene, directional_light
from mmvi_client.cli import main


def test_console_script_is_installed() -> None:
    exe = shutil.which("mmvi-client") or str(Path(sys.executable).with_name("mmvi-client"))
    out = subprocess.run([exe, "--version"], capture_output=True, text=True, check=True)
    assert out.stdout.startswith("mmvi-client ")


def test_render_series(server, tmp_path: Path, capsys) -> None:
    scene = tmp_path / "s.json"
    Scene.build(lights=[directional_light(10, 40), directional_light(190, 20)]).save(scene)
    rc = main(["render", "--url", server.url, "--volume", "demo", "--scene", str(scene), "--out", str(tmp_path / "o"), "--size", "24x16"])
    assert rc == 0
    img = Image.open(tmp_path / "o" / "demo.png")
    assert img.size == (24, 16)


def test_render_orbit_to_gif(server, tmp_path: Path) -> None:
    out = tmp_path / "orbit"
    rc = main(["render", "--url", server.url, "--volume", "demo", "--out", str(out), "--size", "16x16", "--orbit", "4", "--movie", "gif"])
    assert rc == 0
    frames = sorted(p.name for p in out.glob("demo-*.png"))
    assert frames == ["demo-000.png", "demo-001.png", "demo-002.png", "demo-003.png"]
    gif = Image.open(out / "demo.gif")
    assert gif.n_frames == 4
    # The camera turned: the frames differ.
    a, b = (Image.open(out / f).tobytes() for f in ("demo-000.png", "demo-002.png"))
    assert a != b
    assert not [p for p in out.iterdir() if p.name.startswith(".")], "no temporary files left"


def test_server_errors_exit_1_with_code(server, tmp_path: Path, capsys) -> None:
    rc = main(["render", "--url", server.url, "--volume", "nope", "--out", str(tmp_path)])
    assert rc == 1
    assert "volume_not_found" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"camera": {"fov_y_deg": 200}}))
    rc = main(["render", "--url", server.url, "--volume", "demo", "--scene", str(bad), "--out", str(tmp_path)])
    assert rc == 2
    assert "camera.fov_y_deg" in capsys.readouterr().err
    assert list(tmp_path.glob("*.png")) == []


def test_volumes_and_health(server, capsys) -> None:
    assert main(["volumes", "--url", server.url]) == 0
    assert "demo" in [v["id"] for v in json.loads(capsys.readouterr().out)]
    assert main(["health", "--url", server.url]) == 0
    assert json.loads(capsys.readouterr().out)["status"] == "ok"


def test_unreachable_server_exits_1(tmp_path: Path, capsys) -> None:
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc = main(["health", "--url", f"http://127.0.0.1:{port}", "--timeout", "5"])
    assert rc == 1
    assert f"127.0.0.1:{port}" in capsys.readouterr().err

"""``mmvi-client``: figure series and turntables from the command line.

    mmvi-client render --url http://127.0.0.1:8080 --volume demo --scene s.json --out figs/
    mmvi-client render --volume demo --volume ch2 --scene s.json --out figs/ --orbit 36 --movie gif
    mmvi-client volumes --url http://127.0.0.1:8080
    mmvi-client health

``render`` writes ``OUT/VOLUME.png`` for each ``--volume``; with ``--orbit N`` it writes ``N``
frames ``OUT/VOLUME-000.png`` ... with the camera turned by 360/N degrees each (the lights stay
where they are unless ``--orbit-lights``), and with ``--movie gif`` (or ``mp4``) also
``OUT/VOLUME.gif`` through imageio. Every file is written all or nothing. Exit status 0 when
everything was written, 1 on a server error (the server's code and message on stderr), 2 on a
usage error.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import httpx

from . import __version__
from .client import Client
from .errors import MmviError
from .scene import Scene, SceneError


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = text.lower().split("x")
        size = (int(w), int(h))
    except ValueError:
        raise argparse.ArgumentTypeError(f"`{text}` is not WIDTHxHEIGHT, e.g. 512x512") from None
    if size[0] < 1 or size[1] < 1:
        raise argparse.ArgumentTypeError(f"`{text}`: width and height must be at least 1")
    return size


def _positive(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"`{text}` is not an integer") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"`{text}` must be at least 1")
    return n


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mmvi-client", description="Client of an mmvi server.")
    p.add_argument("--version", action="version", version=f"mmvi-client {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--url", default=os.environ.get("MMVI_URL", "http://127.0.0.1:8080"), help="server URL (env MMVI_URL)")
    common.add_argument("--token", default=os.environ.get("MMVI_TOKEN"), help="bearer token (env MMVI_TOKEN)")
    common.add_argument("--timeout", type=float, default=60.0, help="seconds per request (default 60)")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("render", parents=[common], help="render volumes to PNG/JPEG files (figure series, turntables)")
    r.add_argument("--volume", action="append", required=True, help="volume id; repeat for several")
    r.add_argument("--scene", type=Path, help="scene JSON (e.g. the viewer's Export JSON); default: the volume's")
    r.add_argument("--out", type=Path, required=True, help="output folder (created if missing)")
    r.add_argument("--size", type=_size, default=(512, 512), help="WIDTHxHEIGHT (default 512x512)")
    r.add_argument("--algorithm", help="deferred, standard or reference (default: the server's)")
    r.add_argument("--format", choices=("png", "jpeg"), default="png")
    r.add_argument("--quality", type=int, help="JPEG quality 1-100")
    r.add_argument("--orbit", type=_positive, help="N frames turning the camera once around")
    r.add_argument("--orbit-lights", action="store_true", help="turn the lights with the camera")
    r.add_argument("--movie", choices=("gif", "mp4"), help="with --orbit: also an animation (needs imageio)")
    r.add_argument("--fps", type=float, default=12.0, help="frames per second of --movie (default 12)")

    sub.add_parser("volumes", parents=[common], help="list the volumes (JSON)")
    sub.add_parser("health", parents=[common], help="the server's health (JSON)")
    return p


def _orbit_scene(base: dict[str, Any], default: dict[str, Any], i: int, n: int, lights: bool) -> dict[str, Any]:
    """The scene of orbit frame ``i`` of ``n``: the camera (and with ``lights`` every light)
    turned by ``360 i / n`` degrees of azimuth from where ``base`` (over the volume's default
    scene) has it."""
    full = Scene(default).merged(base)
    step = 360.0 * i / n
    cam = dict(full.get("camera") or {})
    cam["azimuth_deg"] = float(cam.get("azimuth_deg", 30.0)) + step
    out = dict(base)
    out["camera"] = {**dict(base.get("camera") or {}), "azimuth_deg": cam["azimuth_deg"]}
    if lights:
        ls = full.get("lights")
        if ls is None:
            ls = [{}]
        out["lights"] = [{**light, "azimuth_deg": float(light.get("azimuth_deg", -40.0)) + step} for light in ls]
    return out


def _write_movie(path: Path, frames: list[Any], fps: float, kind: str) -> None:
    try:
        import imageio.v2 as imageio
    except ImportError:
        raise SystemExit("mmvi-client: --movie needs imageio (pip install 'mmvi-client[movie]')") from None
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        if kind == "gif":
            imageio.mimsave(tmp, frames, format="GIF", duration=1.0 / fps, loop=0)
        else:
            imageio.mimsave(tmp, frames, fps=fps)  # needs imageio-ffmpeg
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _render(args: argparse.Namespace) -> int:
    scene: dict[str, Any] = {}
    if args.scene is not None:
        try:
            scene = Scene.load(args.scene)
        except (OSError, SceneError) as e:
            print(f"mmvi-client: {args.scene}: {e}", file=sys.stderr)
            return 2
    if args.movie and not args.orbit:
        print("mmvi-client: --movie needs --orbit N", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    ext = "jpg" if args.format == "jpeg" else "png"
    with Client(args.url, token=args.token, timeout=args.timeout) as c:
        for vol in args.volume:
            if not args.orbit:
                f = c.render(vol, scene, algorithm=args.algorithm, size=args.size, format=args.format, quality=args.quality)
                f.save(args.out / f"{vol}.{ext}")
                print(args.out / f"{vol}.{ext}")
                continue
            default = c.volume(vol)["default_scene"]
            arrays = []
            for i in range(args.orbit):
                s = _orbit_scene(scene, default, i, args.orbit, args.orbit_lights)
                f = c.render(vol, s, algorithm=args.algorithm, size=args.size, format=args.format, quality=args.quality)
                name = args.out / f"{vol}-{i:03d}.{ext}"
                f.save(name)
                print(name)
                if args.movie:
                    arrays.append(f.array()[:, :, :3])
            if args.movie:
                movie = args.out / f"{vol}.{args.movie}"
                _write_movie(movie, arrays, args.fps, args.movie)
                print(movie)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """The console script's entry point."""
    args = parser().parse_args(argv)
    try:
        if args.command == "render":
            return _render(args)
        with Client(args.url, token=args.token, timeout=args.timeout) as c:
            out = c.volumes() if args.command == "volumes" else c.health()
        print(json.dumps(out, indent=2))
        return 0
    except MmviError as e:
        print(f"mmvi-client: {e}", file=sys.stderr)
        return 1
    except (OSError, httpx.HTTPError) as e:
        print(f"mmvi-client: {args.url}: {e}", file=sys.stderr)
        return 1


__all__ = ["main", "parser"]

if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""The Python client's must-show, end to end against a running ``mmvi serve`` (with a data
directory, so uploads are allowed):

1. renders the demo with two lights to a numpy array and checks it equals, byte for byte, the
   PNG that a plain ``POST /api/render`` of the same scene answers;
2. uploads the Colin27 trio (``ch2.nii.gz``, ``ch2bet.nii.gz``, ``aal.nii.gz``) with a
   progress bar, waits for the job and renders the new volume;
3. streams 10 frames from a WebSocket session while turning a light once around.

    python examples/must_show.py --url http://127.0.0.1:8080 --data DIR --out /tmp/must-show

``--data`` is the folder with the Colin27 files (default: ``$MMVI_TEST_DATA``, else the
repository's ``.cache/test-data``, else the data mirror beside the repository). It writes
the images it made to ``--out`` and prints one line per step; exit status 0 when every check
held.
"""

from __future__ import annotations

import argparse
import io
import os
import sys
import time
from pathlib import Path

import httpx
import numpy as np
from PIL import Image

from mmvi_client import Client, Scene, directional_light, point_light

MANIFEST = """\
name = "colin27"

[[modality]]
name = "T1"
path = "ch2.nii.gz"

[[modality]]
name = "brain"
path = "ch2bet.nii.gz"

[[modality]]
name = "atlas"
path = "aal.nii.gz"
labels = true
"""


def default_data_dir() -> Path:
    if os.environ.get("MMVI_TEST_DATA"):
        return Path(os.environ["MMVI_TEST_DATA"])
    repo = Path(__file__).resolve().parents[3]
    for c in (repo / ".cache" / "test-data", repo.parent / "shared" / "data"):
        if (c / "ch2.nii.gz").is_file():
            return c
    return repo / ".cache" / "test-data"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--url", default="http://127.0.0.1:8080")
    ap.add_argument("--token")
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path("must-show"))
    ap.add_argument("--size", type=int, default=128, help="square render size (default 128)")
    ap.add_argument("--volume-id", default="colin27")
    ap.add_argument("--clusters", type=int, default=None, help="K of the upload's transform (server default 4096)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args()
    data = args.data or default_data_dir()
    args.out.mkdir(parents=True, exist_ok=True)
    size = (args.size, args.size)
    c = Client(args.url, token=args.token, timeout=600)

    # 1. Two lights, to an array, equal to the plain REST answer.
    scene = Scene.build(
        lights=[
            directional_light(-50, 45, color=(1.0, 0.97, 0.92), intensity=1.4),
            point_light(120, 10, 3.0, color=(0.35, 0.55, 1.0), intensity=2.0),
        ]
    )
    frame = c.render("demo", scene, size=size)
    arr = frame.array()
    headers = {"Authorization": f"Bearer {args.token}"} if args.token else {}
    raw = httpx.post(
        args.url.rstrip("/") + "/api/render",
        json={"volume": "demo", "scene": scene, "width": size[0], "height": size[1], "format": "png"},
        headers=headers,
        timeout=600,
    )
    raw.raise_for_status()
    assert frame.data == raw.content, "the client's PNG is the server's, byte for byte"
    assert np.array_equal(arr, np.asarray(Image.open(io.BytesIO(raw.content)).convert("RGBA")))
    assert arr.shape == (size[1], size[0], 4) and arr.dtype == np.uint8
    frame.save(args.out / "demo-two-lights.png")
    print(f"1. demo, two lights: array {arr.shape} {arr.dtype} equal to POST /api/render byte for byte "
          f"({len(raw.content)} PNG bytes, {frame.header['algorithm']}, {frame.stats['lights']} lights)")

    # 2. Upload the Colin27 trio with progress, wait, render.
    files = [data / "ch2.nii.gz", data / "ch2bet.nii.gz", data / "aal.nii.gz"]
    t0 = time.monotonic()
    job = c.upload(args.volume_id, files, manifest=MANIFEST, clusters=args.clusters, progress=not args.no_progress)
    t1 = time.monotonic()
    job.wait()
    t2 = time.monotonic()
    meta = c.volume(args.volume_id)
    names = [m["name"] for m in meta["modalities"]]
    assert names == ["T1", "brain", "atlas"], names
    colin = c.render(args.volume_id, size=size)
    colin.save(args.out / f"{args.volume_id}.png")
    visible = int((colin.array()[:, :, :3].max(axis=2) > 30).sum())
    assert visible > 0, "the head is visible"
    print(f"2. uploaded {sum(f.stat().st_size for f in files)} bytes as `{args.volume_id}` "
          f"in {t1 - t0:.1f} s (job {job.id}: {job.info['state']} after {t2 - t1:.1f} s more); grid {meta['dims']}, K = {meta['clusters']}; "
          f"rendered {colin.width}x{colin.height}, {visible} lit pixels")

    # 3. Ten frames from a session while a light turns once around.
    with c.session("demo", size=size) as s:
        s.next_frame(still=True)  # after hello: a preview, finer steps, the still
        frames = []
        for i in range(10):
            seq = s.send_scene({"lights": [directional_light(-50 + 36 * i, 45, intensity=1.4)]})
            f = s.next_frame(after=seq)
            frames.append(f)
            f.save(args.out / f"turn-{i:02d}.{'jpg' if f.format == 'jpeg' else 'png'}")
        assert len(frames) == 10
        seqs = [f.header["scene_seq"] for f in frames]
        assert seqs == sorted(seqs)
        still = s.still()
        still.save(args.out / "turn-still.png")
    kinds = ", ".join(f"{f.header['frame']}:{'still' if f.still else f.format}" for f in frames)
    print(f"3. session: 10 frames while the light turned ({kinds}); final still {still.width}x{still.height}")
    c.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""REST against a real server: metadata, renders to arrays, and the server's error codes."""

from __future__ import annotations

import io

import httpx
import numpy as np
import pytest
from PIL import Image

import mmvi_client as mc
from mmvi_client import Client, Scene, directional_light, point_light

SIZE = (64, 64)

TWO_LIGHTS = Scene.build(
    lights=[
        directional_light(-50, 45, color=(1.0, 0.97, 0.92), intensity=1.4),
        point_light(120, 10, 3.0, color=(0.3, 0.5, 1.0), intensity=2.0),
    ]
)


def test_health_names_the_algorithms(client: Client) -> None:
    h = client.health()
    assert h["status"] == "ok"
    assert "deferred" in h["algorithms"] and h["default_algorithm"] == "deferred"
    assert h["protocol"] == mc.PROTOCOL_VERSION
    assert h["uploads"] is True


def test_volumes_and_metadata(client: Client) -> None:
    ids = [v["id"] for v in client.volumes()]
    assert "demo" in ids
    meta = client.volume("demo")
    names = [m["name"] for m in meta["modalities"]]
    assert names == ["CT", "MRI", "vessels", "labels"]
    for m in meta["modalities"]:
        assert m["histogram"]["bins"] == 256 and len(m["histogram"]["counts"]) == 256
    # The curated default scene of the demo is a valid scene for it, by our checks too.
    Scene(meta["default_scene"]).validate(names)
    assert meta["dims"] == [32, 32, 32]


def test_render_is_the_servers_png_byte_for_byte(server, client: Client) -> None:
    frame = client.render("demo", TWO_LIGHTS, size=SIZE)
    raw = httpx.post(
        server.url + "/api/render",
        json={"volume": "demo", "scene": TWO_LIGHTS, "width": SIZE[0], "height": SIZE[1]},
        timeout=900,
    )
    assert raw.status_code == 200 and raw.headers["content-type"] == "image/png"
    assert frame.data == raw.content
    a = frame.array()
    assert a.shape == (64, 64, 4) and a.dtype == np.uint8
    assert np.array_equal(a, np.asarray(Image.open(io.BytesIO(raw.content)).convert("RGBA")))
    assert (a[:, :, 3] == 255).all()
    assert a[:, :, :3].max() > 50, "the demo is visible"
    assert frame.header["algorithm"] == "deferred"
    assert frame.stats is not None and frame.stats["lights"] == 2
    assert frame.stats["deferred"]["passes"], "the deferred renderer's per-pass figures"
    assert frame._repr_png_() == frame.data


def test_two_lights_differ_from_one(client: Client) -> None:
    one = client.render("demo", Scene.build(lights=[directional_light(-50, 45)]), size=SIZE).array()
    two = client.render("demo", TWO_LIGHTS, size=SIZE).array()
    assert not np.array_equal(one, two)


def test_render_jpeg_and_other_algorithms(client: Client) -> None:
    j = client.render("demo", size=(48, 32), format="jpeg", quality=80, algorithm="standard")
    assert j.format == "jpeg" and j.data[:2] == b"\xff\xd8"
    assert j.array().shape == (32, 48, 4)
    assert j.header["algorithm"] == "standard"
    png = j._repr_png_()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_frame_save_writes_the_bytes(client: Client, tmp_path) -> None:
    f = client.render("demo", size=(16, 16))
    f.save(tmp_path / "a.png")
    assert (tmp_path / "a.png").read_bytes() == f.data
    assert [p.name for p in tmp_path.iterdir()] == ["a.png"], "no temporary files left"


def test_unknown_volume_is_volume_not_found(client: Client) -> None:
    with pytest.raises(mc.VolumeNotFound) as e:
        client.render("no-such-volume", size=SIZE)
    assert e.value.status == 404 and "no-such-volume" in e.value.message
    with pytest.raises(mc.VolumeNotFound):
        client.volume("no-such-volume")
    assert isinstance(e.value, mc.NotFound) and isinstance(e.value, mc.MmviError)


def test_huge_frame_is_frame_too_large(client: Client) -> None:
    with pytest.raises(mc.FrameTooLarge) as e:
        client.render("demo", size=(100000, 100000))
    assert e.value.message == "frame 100000x100000 exceeds the limit of 4096x4096 pixels"
    assert e.value.status == 400


def test_bad_scene_is_invalid_with_the_servers_message(client: Client) -> None:
    with pytest.raises(mc.Invalid) as e:
        client.render("demo", {"camera": {"fov_y_deg": 200}}, size=SIZE)
    assert e.value.message == "scene.camera.fov_y_deg: 200 is out of range [0, 160]"
    with pytest.raises(mc.Invalid) as e:
        client.render("demo", algorithm="fastest", size=SIZE)
    assert e.value.message.startswith("algorithm: ")


def test_unknown_job_and_forbidden_delete(client: Client) -> None:
    with pytest.raises(mc.JobNotFound):
        client.job("job-0-nothing")
    with pytest.raises(mc.Forbidden) as e:
        client.delete_volume("demo")
    assert e.value.status == 403
    with pytest.raises(mc.VolumeNotFound):
        client.delete_volume("never-uploaded")


def test_nan_never_leaves_the_client(client: Client) -> None:
    with pytest.raises(ValueError):
        client.render("demo", {"camera": {"azimuth_deg": float("nan")}}, size=SIZE)


def test_tokens_roles_and_limits(secured) -> None:
    with Client(secured.url) as anon:
        assert anon.health()["auth"] is True, "health needs no token"
        with pytest.raises(mc.Unauthorized) as e:
            anon.volumes()
        assert e.value.status == 401
    with Client(secured.url, token="wrong-token-0123456789") as bad:
        with pytest.raises(mc.Unauthorized):
            bad.render("demo", size=SIZE)
        with pytest.raises(mc.Unauthorized):
            bad.session("demo", size=SIZE)
    with Client(secured.url, token=mc_tokens()["viewer"]) as viewer:
        assert viewer.render("demo", size=(16, 16)).array().shape == (16, 16, 4)
        with pytest.raises(mc.Forbidden):
            viewer.upload("x1", {"a.nrrd": b"NRRD0004\n"}, progress=False)
    with Client(secured.url, token=mc_tokens()["editor"]) as editor:
        with pytest.raises(mc.PayloadTooLarge) as e:
            editor.upload("big", {"big.raw": b"\0" * 100_000}, progress=False)
        assert e.value.status == 413
        assert [p.name for p in secured.data_dir.iterdir() if not p.name.startswith(".")] == []


def test_frame_quota_is_a_quota_error_with_retry_after(secured) -> None:
    from conftest import QUOTA_TOKEN

    with Client(secured.url, token=QUOTA_TOKEN) as limited:
        with pytest.raises(mc.QuotaError) as e:
            limited.render("demo", size=(16, 16))
        assert e.value.status == 429 and e.value.code == "quota"
        assert e.value.retry_after == 60, "a frame over the whole quota: the full minute"
        assert isinstance(e.value, mc.RateLimited)
    with Client(secured.url, token=mc_tokens()["viewer"]) as viewer:
        assert viewer.render("demo", size=(16, 16)).array().shape == (16, 16, 4), "others are served"


def mc_tokens() -> dict[str, str]:
    from conftest import TOKENS

    return TOKENS


def test_client_errors_carry_code_and_message() -> None:
    e = mc.error_for("volume_not_found", "volume `x` not found", status=404)
    assert type(e) is mc.VolumeNotFound and str(e) == "volume_not_found: volume `x` not found"
    unknown = mc.error_for("brand_new_code", "later servers may add codes")
    assert type(unknown) is mc.MmviError and unknown.code == "brand_new_code"


def test_every_server_error_code_has_its_class() -> None:
    """The codes in the server's error type, its WebSocket session and the protocol's table."""
    import re

    from conftest import REPO

    rust = (REPO / "server/src/service/error.rs").read_text()
    ws = (REPO / "server/src/service/ws.rs").read_text()
    proto = (REPO / "docs/protocol.md").read_text()
    codes = set(re.findall(r'=> "([a-z_]+)"', rust))
    codes |= set(re.findall(r'self\.error\(\s*"([a-z_]+)"', ws))
    table = proto.split("| code | when | connection |", 1)[1].split("\n\n", 1)[0]
    codes |= set(re.findall(r"^\| `([a-z_]+)` \|", table, flags=re.M))
    assert {"volume_not_found", "unauthorized", "frame_too_large", "bad_json", "hello_timeout"} <= codes
    missing = sorted(codes - set(mc.ERROR_CLASSES))
    assert not missing, f"no exception class for {missing}"

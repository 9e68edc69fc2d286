"""Scene helpers: building, merging, files, and checks whose messages are the server's."""

from __future__ import annotations

import json

import numpy as np
import pytest

import mmvi_client as mc
from mmvi_client import Client, Scene, SceneError, camera, directional_light, merge, point_light, transfer_function

DEMO_MODALITIES = ["CT", "MRI", "vessels", "labels"]

#: Scenes the server refuses, each with the field its error names.
BAD_SCENES = [
    ({"camera": {"fov_y_deg": 200}}, "camera.fov_y_deg"),
    ({"camera": {"distance": 0}}, "camera.distance"),
    ({"camera": {"elevation_deg": -90.5}}, "camera.elevation_deg"),
    ({"camera": {"azimuth_deg": 36000.5}}, "camera.azimuth_deg"),
    ({"camera": {"zoom": 2}}, "camera"),
    ({"camera": {"fov_y_deg": "wide"}}, "camera.fov_y_deg"),
    ({"lights": [{"type": "spot"}]}, "lights[0].type"),
    ({"lights": [{"intensity": -1}]}, "lights[0].intensity"),
    ({"lights": [{"color": [1, 2, 0]}]}, "lights[0].color[1]"),
    ({"lights": [{"color": [1, 0.5]}]}, "lights[0].color"),
    ({"lights": [{"type": "point", "distance": 0}]}, "lights[0].distance"),
    ({"lights": [{}] * 17}, "lights"),
    ({"quality": {"layers": 30}}, "quality.layers"),
    ({"quality": {"step_voxels": 0.01}}, "quality.step_voxels"),
    ({"quality": {"entry_points": "fast"}}, "quality.entry_points"),
    ({"quality": {"light_oversampling": 8}}, "quality.light_oversampling"),
    ({"quality": {"vis_classification": "both"}}, "quality.vis_classification"),
    ({"shading": {"phase_g": 1}}, "shading.phase_g"),
    ({"shading": {"gradient_shading": 1.5}}, "shading.gradient_shading"),
    ({"ambient": 11}, "ambient"),
    ({"ambient": True}, "ambient"),
    ({"background": [0, 0, 1.1]}, "background[2]"),
    ({"transfer_functions": {"CT": {"points": []}}}, "transfer_functions.CT.points"),
    ({"transfer_functions": {"CT": {"points": [[0.5, 0, 0, 0, 0], [0.2, 0, 0, 0, 0]]}}}, "transfer_functions.CT.points[1][0]"),
    ({"transfer_functions": {"CT": {"points": [[0.5, 0, 0, 0, 2]]}}}, "transfer_functions.CT.points[0][4]"),
    ({"transfer_functions": {"PET": {"points": [[0, 1, 1, 1, 0.1]]}}}, "transfer_functions.PET"),
    ({"frobnicate": 1}, "frobnicate"),
    ({"shading": {"phase": 1}}, "shading.phase"),
    ({"clip": {"box": [[0, 0, 0], [1, 1.5, 1]]}}, "clip.box[1][1]"),
    ({"clip": {"box": [[0.6, 0, 0], [0.5, 1, 1]]}}, "clip.box[0][0]"),
    ({"clip": {"box": [[0, 0, 0]]}}, "clip.box"),
    ({"clip": {"box": [[0, 0], [1, 1, 1]]}}, "clip.box[0]"),
    ({"clip": {"boxes": []}}, "clip.boxes"),
    ({"clip": {"planes": [{"normal": [0, 0, 0], "offset": 0}]}}, "clip.planes[0].normal"),
    ({"clip": {"planes": [{"normal": [1, 0, 0], "offset": 1e9}]}}, "clip.planes[0].offset"),
    ({"clip": {"planes": [{"normal": [1, 0, 0]}]}}, "clip.planes[0]"),
    ({"clip": {"planes": [{"normal": [1, 0, 0], "offset": 0, "flip": True}]}}, "clip.planes[0].flip"),
    ({"clip": {"planes": [{"normal": [1, 0, 0], "offset": 0}] * 5}}, "clip.planes"),
    ({"clip": {"planes": {"normal": [1, 0, 0]}}}, "clip.planes"),
    # Two errors: the server reads its (sorted) keys in order, so it names `ambient` first.
    ({"shading": {"phase_g": "x"}, "ambient": "y"}, "ambient"),
    ({"lights": [{"type": "point", "intensity": "x", "color": "red"}]}, "lights[0].color"),
]


@pytest.mark.parametrize("patch,field", BAD_SCENES, ids=[f for _, f in BAD_SCENES])
def test_refused_as_the_server_refuses(client: Client, demo_default: dict, patch: dict, field: str) -> None:
    # What the server does with a partial scene: merge it into the volume's default, check.
    with pytest.raises(SceneError) as local:
        Scene(demo_default).merged(patch).validate(DEMO_MODALITIES)
    assert local.value.field.startswith(field), local.value.field
    assert isinstance(local.value, mc.Invalid) and isinstance(local.value, ValueError)
    with pytest.raises(mc.Invalid) as remote:
        client.render("demo", patch, size=(8, 8))
    assert remote.value.message == local.value.api_message


@pytest.fixture(scope="module")
def demo_default(server) -> dict:
    with Client(server.url) as c:
        return c.volume("demo")["default_scene"]


def test_valid_scenes_pass(client: Client) -> None:
    s = Scene.build(
        camera=camera(azimuth_deg=60, elevation_deg=10, distance=3.5, fov_y_deg=0),
        lights=[directional_light(-40, 50), point_light(120, 10, 3.0, color=(1, 0.8, 0.6), intensity=2)],
        transfer_functions={"CT": [[0, 1, 1, 1, 0], [0.7, 1, 0.9, 0.8, 0.03]]},
        ambient=0.2,
        background=(0.01, 0.01, 0.02),
        shading={"phase_g": 0.3, "gradient_shading": 0.6},
        quality={"step_voxels": 0.5, "layers": 15, "entry_points": "paper", "light_oversampling": 1},
    )
    s.validate(DEMO_MODALITIES)
    assert client.render("demo", s, size=(8, 8)).array().shape == (8, 8, 4)
    Scene({}).validate()
    assert Scene({}).normalized()["quality"]["layers"] == 31
    assert "clip" not in Scene({}).normalized()


def test_a_clip_cuts_the_frame_and_round_trips(client: Client) -> None:
    base = Scene.build(camera=camera(azimuth_deg=60, elevation_deg=10))
    cut = base.merged({"clip": mc.clip(box=((0, 0, 0), (0.5, 1, 1)), planes=[mc.clip_plane([0, 0, 1], 0.2)])})
    cut.validate(DEMO_MODALITIES)
    assert cut.normalized()["clip"] == {"box": [[0.0, 0.0, 0.0], [0.5, 1.0, 1.0]], "planes": [{"normal": [0.0, 0.0, 1.0], "offset": float(np.float32(0.2))}]}
    whole = client.render("demo", base, size=(32, 32)).array().astype(float)
    clipped = client.render("demo", cut, size=(32, 32)).array().astype(float)
    assert abs(whole - clipped).mean() > 1.0, "the clip did not change the frame"
    # `clip: None` in a patch removes it again (RFC 7386).
    back = cut.merged({"clip": None})
    assert "clip" not in back.normalized()


def test_docs_scenes_load(client: Client) -> None:
    from conftest import REPO

    for name in ("scene.json", "demo-scene.json"):
        s = Scene.load(REPO / "docs" / name)
        s.validate(DEMO_MODALITIES)
    # The demo's default scene is the curated docs/demo-scene.json, normalized by the server.
    assert client.volume("demo")["default_scene"] == Scene.load(REPO / "docs" / "demo-scene.json").normalized()


def test_save_and_load_round_trip(tmp_path) -> None:
    s = Scene.build(lights=[directional_light(10, 20)], transfer_functions={"CT": transfer_function([[0, 1, 1, 1, 0.5]])})
    s.save(tmp_path / "s.json")
    text = (tmp_path / "s.json").read_text()
    assert text.endswith("}\n") and "\n  " in text, "the viewer's layout: two-space indent, final newline"
    assert Scene.load(tmp_path / "s.json") == s
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.json"]


def test_load_refuses_what_is_not_a_scene(tmp_path) -> None:
    (tmp_path / "a.json").write_text("[1, 2]")
    (tmp_path / "b.json").write_text("{")
    (tmp_path / "c.json").write_text(json.dumps({"camera": {"fov_y_deg": 500}}))
    for name in ("a.json", "b.json"):
        with pytest.raises(SceneError):
            Scene.load(tmp_path / name)
    with pytest.raises(SceneError) as e:
        Scene.load(tmp_path / "c.json")
    assert str(e.value) == "scene: camera.fov_y_deg: 500 is out of range [0, 160]"


def test_merge_is_rfc_7386() -> None:
    base = {"a": 1, "b": {"c": 2, "d": 3}, "e": [1, 2]}
    patch = {"a": None, "b": {"c": 5}, "e": [9], "f": True}
    assert merge(base, patch) == {"b": {"c": 5, "d": 3}, "e": [9], "f": True}
    assert base == {"a": 1, "b": {"c": 2, "d": 3}, "e": [1, 2]}, "inputs unchanged"
    s = Scene.build(camera=camera()).merged({"camera": {"azimuth_deg": 90}})
    assert s["camera"]["azimuth_deg"] == 90 and s["camera"]["distance"] == 4.0


def test_numbers_print_as_the_server_prints_them() -> None:
    with pytest.raises(SceneError) as e:
        Scene({"quality": {"step_voxels": 0.01}}).validate()
    assert e.value.reason == "0.01 is out of range [0.05, 16]"
    with pytest.raises(SceneError) as e:
        Scene({"shading": {"phase_g": -1}}).validate()
    assert e.value.reason == "-1 is out of range [-0.99, 0.99]"

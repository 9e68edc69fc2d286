"""WebSocket sessions against a real server: stills equal REST renders, interactive frames
while a light turns, the server's errors raised as their classes."""

from __future__ import annotations

import numpy as np
import pytest

import mmvi_client as mc
from mmvi_client import Client, directional_light

SIZE = (64, 64)


def test_hello_gives_ready_and_a_still(client: Client) -> None:
    with client.session("demo", size=SIZE) as s:
        assert s.ready["protocol"] == mc.PROTOCOL_VERSION
        assert s.algorithm == "deferred" and s.size == SIZE
        assert [m["name"] for m in s.ready["volume"]["modalities"]] == ["CT", "MRI", "vessels", "labels"]
        # A preview within the server's budget, finer steps, then the still.
        frames = [s.next_frame()]
        while not frames[-1].still:
            frames.append(s.next_frame())
        assert all(f.refining and f.quality["scale"] < 1.0 for f in frames[:-1])
        first = frames[-1]
        assert first.format == "png" and first.header["scene_seq"] == 1 and not first.refining
        assert first.quality["scale"] == 1.0
        assert first.array().shape == (64, 64, 4)


def test_still_equals_rest_render_byte_for_byte(client: Client) -> None:
    scene = {"lights": [directional_light(-50, 45), directional_light(100, 20, color=(1.0, 0.5, 0.2))]}
    with client.session("demo", size=SIZE, scene=scene) as s:
        still = s.still()
        assert still.stats is not None and still.stats["lights"] == 2
        rest = client.render("demo", scene, size=SIZE)
        assert still.data == rest.data
        assert np.array_equal(still.array(), rest.array())


def test_turning_a_light_streams_frames(client: Client) -> None:
    with client.session("demo", size=SIZE) as s:
        s.next_frame(still=True)  # the still after hello
        seen = []
        for i in range(10):
            seq = s.send_scene({"lights": [directional_light(-50 + 36 * i, 45)]})
            f = s.next_frame(after=seq)
            assert f.header["scene_seq"] >= seq
            seen.append(f)
        assert len(seen) == 10
        # Interactive frames: JPEG at the quality level's scale of the size (at most
        # interactive_scale; the server's frame-time budget picks it); the last scene is held.
        inter = [f for f in seen if not f.still]
        assert inter, "frames while the scene changes are interactive"
        cap = s.ready["interactive_scale"]
        for f in inter:
            scale = f.header["quality"]["scale"]
            assert f.format == "jpeg" and scale <= cap and f.width == round(SIZE[0] * scale), f.header
        assert s.scene["lights"][0]["azimuth_deg"] == -50 + 36 * 9
        final = s.still()
        assert final.header["scene_seq"] == s.scene_seq and final.width == SIZE[0]


def test_iteration_yields_interactive_then_still(client: Client) -> None:
    with client.session("demo", size=SIZE) as s:
        s.next_frame()
        seq = s.send_scene({"camera": {"azimuth_deg": 80}})
        kinds = []
        for f in s:
            if f.header["scene_seq"] < seq:
                continue
            kinds.append(f.still)
            if f.still:
                break
        assert kinds[-1] is True  # the still after still_delay_ms


def test_bad_scene_is_refused_locally_with_the_servers_words(client: Client) -> None:
    with client.session("demo", size=SIZE) as s:
        with pytest.raises(mc.SceneError) as local:
            s.send_scene({"camera": {"fov_y_deg": 200}})
        # The same patch, left to the server: its error, the same message, and the session goes on.
        seq = s.send_scene({"camera": {"fov_y_deg": 200}}, validate=False)
        with pytest.raises(mc.Invalid) as remote:
            while True:
                s.next_frame()
        assert remote.value.message == local.value.api_message
        assert s.scene_seq == seq - 1, "a refused patch makes no new version"
        ok = s.send_scene({"camera": {"fov_y_deg": 40}})
        assert s.next_frame(after=ok).header["scene_seq"] >= ok


def test_unknown_modality_is_refused(client: Client) -> None:
    with client.session("demo", size=SIZE) as s:
        with pytest.raises(mc.SceneError) as local:
            s.send_scene({"transfer_functions": {"PET": {"points": [[0, 1, 1, 1, 0.1]]}}})
        s.send_scene({"transfer_functions": {"PET": {"points": [[0, 1, 1, 1, 0.1]]}}}, validate=False)
        with pytest.raises(mc.Invalid) as remote:
            while True:
                s.next_frame()
        assert remote.value.message == local.value.api_message


def test_resize_and_frame_too_large(client: Client) -> None:
    with client.session("demo", size=SIZE) as s:
        seq = s.resize(40, 30)
        f = s.next_frame(after=seq, still=True)
        assert (f.width, f.height) == (40, 30) and f.array().shape == (30, 40, 4)
        s.resize(10000, 10)
        with pytest.raises(mc.FrameTooLarge):
            while True:
                s.next_frame()


def test_unknown_volume_in_hello(client: Client) -> None:
    with pytest.raises(mc.VolumeNotFound):
        client.session("no-such-volume", size=SIZE)

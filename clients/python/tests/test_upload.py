"""Uploads against a real server: progress over bytes and stages, jobs, refusals, cancel,
delete."""

from __future__ import annotations

import gzip

import pytest

import mmvi_client as mc
from mmvi_client import Client

from conftest import find_test_data

BRAIN = "brain1_image.nrrd"
LESION = "brain1_label.nrrd"
MANIFEST = f"""\
name = "brain1"
[[modality]]
name = "MRI"
path = "{BRAIN}"
[[modality]]
name = "lesion"
path = "{LESION}"
labels = true
"""


def listed(client: Client) -> set[str]:
    return {v["id"] for v in client.volumes()}


def test_upload_with_progress_then_render_and_delete(client: Client) -> None:
    data = find_test_data()
    events: list[tuple[str, float, float, str]] = []
    job = client.upload(
        "brain1",
        [data / BRAIN, data / LESION],
        manifest=MANIFEST,
        clusters=256,
        progress=lambda *e: events.append(e),
    )
    assert job.volume_id == "brain1"
    assert job.wait(timeout=600) is job and job.info["state"] == "succeeded"
    job.wait()  # a finished job answers at once
    sent = [e for e in events if e[0] == "upload"]
    total = (data / BRAIN).stat().st_size + (data / LESION).stat().st_size
    assert sent[-1][1] == sent[-1][2] > total, "every byte of the body was counted"
    assert [e[1] for e in sent] == sorted(e[1] for e in sent)
    stages = [e[3] for e in events if e[0] == "job"]
    assert stages[-1] == "brain1: done"
    assert "brain1" in listed(client)
    meta = client.volume("brain1")
    assert [m["name"] for m in meta["modalities"]] == ["MRI", "lesion"]
    assert meta["clusters"] is not None and meta["clusters"] <= 256
    f = client.render("brain1", size=(32, 32))
    assert f.array().shape == (32, 32, 4)
    with pytest.raises(mc.Conflict):
        client.upload("brain1", [data / BRAIN], progress=False)
    assert client.delete_volume("brain1") == {"deleted": "brain1"}
    assert "brain1" not in listed(client)
    with pytest.raises(mc.VolumeNotFound):
        client.render("brain1", size=(8, 8))


def test_corrupt_file_fails_the_job_and_keeps_nothing(client: Client, server) -> None:
    before = sorted(p.name for p in server.data_dir.iterdir())
    good = (find_test_data() / BRAIN).read_bytes()
    # A gzip NRRD cut in the middle of its data.
    cut = good[: len(good) // 2]
    job = client.upload("cut", {BRAIN: cut}, progress=False)
    with pytest.raises(mc.JobFailed) as e:
        job.wait(timeout=600)
    assert BRAIN in e.value.message, e.value.message
    assert e.value.job["state"] == "failed"
    assert "cut" not in listed(client)
    assert sorted(p.name for p in server.data_dir.iterdir()) == before, "no file, no temporary folder left"


def test_refused_before_a_job_starts(client: Client) -> None:
    with pytest.raises(mc.Invalid) as e:
        client.upload("bad id!", {"a.nrrd": b"x"}, progress=False)
    assert e.value.message.startswith("id: ")
    with pytest.raises(mc.Invalid) as e:
        client.upload("m", {"a.nrrd": b"x"}, manifest='name = "m"\n[[modality]]\nname = "A"\npath = "b.nrrd"\n', progress=False)
    assert e.value.message.startswith("manifest: ")
    with pytest.raises(mc.Invalid):
        client.upload("k", {"a.nrrd": b"x"}, clusters=0, progress=False)
    with pytest.raises(ValueError):
        client.upload("h", {".hidden": b"x"}, progress=False)
    with pytest.raises(ValueError):
        client.upload("e", [], progress=False)


def test_cancel_a_queued_job(client: Client) -> None:
    data = find_test_data()
    # Jobs run one at a time: the second waits behind the first and is cancelled while queued.
    first = client.upload("slow", [data / "ch2.nii.gz"], clusters=4096, progress=False)
    raw = gzip.compress(b"")  # never read: the job is cancelled first
    second = client.upload("queued", {"x.nii.gz": raw}, progress=False)
    info = second.cancel()
    assert info["state"] in ("cancelled", "queued")
    with pytest.raises(mc.JobCancelled):
        second.wait(timeout=600)
    assert second.state == "cancelled"
    first.cancel()
    try:
        first.wait(timeout=600)
    except mc.JobCancelled:
        pass
    else:  # it finished its last stage before the cancel arrived
        client.delete_volume("slow")
    assert not ({"slow", "queued"} & listed(client))

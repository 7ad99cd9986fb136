"""The backend comparison runs end to end at a miniature size and writes what the issue specifies."""
import json
import math

import pytest

from ntdm.experiments.compare_backends import CompareSettings, compare_backends

TINY = CompareSettings(height=24, width=30, focal=112.5, channels=4, texture_size=16, poses=1,
                       mitsuba_fd_spp=32, mitsuba_forward_spp=16, mitsuba_estimates=1,
                       sigmas=(0.2, 1.0), shifts=1, speed_reps=1, speed_channels=8, speed_texture_size=32)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    return out, compare_backends(out, seed=0, settings=TINY, progress=False)


def test_report_has_the_issue_schema(report):
    out, rep = report
    on_disk = json.loads((out / "comparison.json").read_text())
    assert on_disk["scenes"] and on_disk["speed"]
    for sc in on_disk["scenes"]:
        assert {"name", "mask_iou", "feat_l2", "grad"} <= set(sc)
        assert 0.0 <= sc["mask_iou"] <= 1.0
        for backend in ("mitsuba", "raster"):
            assert {"rel_err", "cosine"} <= set(sc["grad"][backend])
    spd = on_disk["speed"]
    assert spd["mitsuba_fwdbwd_ms"] > 0 and spd["raster_fwdbwd_ms"] > 0
    assert math.isclose(spd["ratio_raster_over_mitsuba"], spd["raster_fwdbwd_ms"] / spd["mitsuba_fwdbwd_ms"],
                        rel_tol=1e-6)
    for name in ("comparison.md", "grad_errors.png", "sigma_sweep.png", "speed.png"):
        assert (out / name).stat().st_size > 0


def test_the_two_forwards_agree_on_the_mask(report):
    _, rep = report
    # Even at 24x30 the rims differ by at most a pixel ring: the masks overlap mostly.
    assert min(sc["mask_iou"] for sc in rep["scenes"]) > 0.8


def test_a_rerun_resumes_the_finished_scenes(report):
    out, rep = report
    before = {p.name: p.stat().st_mtime_ns for p in (out / "scenes").iterdir()}
    again = compare_backends(out, seed=0, settings=TINY, progress=False)
    after = {p.name: p.stat().st_mtime_ns for p in (out / "scenes").iterdir()}
    assert before == after
    assert again["scenes"] == rep["scenes"]

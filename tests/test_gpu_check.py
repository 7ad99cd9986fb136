"""scripts/gpu_check.py's gates on hand-made step records: a clean record passes; a NaN anywhere,
a skipped step and a pose disagreement each fail it. (Without a GPU the script exits 2:
tests/test_device.py.)"""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from _scripts import load_script

from ntdm.camera import pose_rotation

gpu_check = load_script("gpu_check")


def _R(azimuth: float, elevation: float = 0.2, theta: float = 0.0) -> list:
    return pose_rotation(azimuth, elevation, theta).double().tolist()


def _results(azimuths: dict[str, float], category: str = "car") -> dict:
    return {name: {"status": "ok", "name": name, "category": category, "R": _R(a)} for name, a in azimuths.items()}


AZ = {f"car/{i:02d}": 0.3 * i for i in range(10)}


def clean_report() -> dict:
    """Every step as a passing run writes it (before the gates are applied)."""
    params = {name: {"grad": 1.0, "fd": 1.0, "rel_err": err} for name, err in
              (("translate_x", 0.012), ("scale", 0.004), ("azimuth", 0.03))}
    bench = [{"name": n, "fwd_ms": 4.0, "fwdbwd_ms": 9.0} for n in gpu_check.BENCH_CONFIGS]
    return {
        "gradcheck": {"params": params, **gpu_check.gate_gradcheck(params)},
        "bench_render": {"configs": bench, "ok": gpu_check.gate_bench(bench)},
        "bench_cpu": {"configs": [dict(c, fwd_ms=40.0, fwdbwd_ms=90.0) for c in bench], "ok": True},
        # 0.5 degrees apart: within the 2-degree gate
        "inference": gpu_check.compare_inference(_results(AZ), _results({k: a + math.radians(0.5)
                                                                          for k, a in AZ.items()})),
    }


def test_a_clean_record_passes():
    ok, failures = gpu_check.verdict(clean_report())
    assert ok and failures == []
    assert clean_report()["inference"]["agree_share"] == 1.0


def test_worst_does_not_skip_a_nan():
    assert max([0.01, math.nan, 0.02]) == 0.02  # why worst() exists: Python's max drops this NaN
    assert math.isnan(gpu_check.worst([0.01, math.nan, 0.02]))
    assert math.isnan(gpu_check.worst([0.01, math.inf]))
    assert math.isnan(gpu_check.worst([]))
    assert gpu_check.worst([0.01, 0.03, 0.02]) == 0.03


@pytest.mark.parametrize("position", [0, 1, 2])
def test_a_nan_gradient_error_fails_the_gradcheck(position):
    params = {f"p{i}": {"rel_err": 0.01} for i in range(3)}
    params[f"p{position}"]["rel_err"] = math.nan
    gate = gpu_check.gate_gradcheck(params)
    assert not gate["ok"] and math.isnan(gate["max_rel_err"])
    report = clean_report()
    report["gradcheck"] = {"params": params, **gate}
    ok, failures = gpu_check.verdict(report)
    assert not ok and failures[0].startswith("gradcheck")


def test_an_error_beyond_the_tolerance_fails_the_gradcheck():
    assert not gpu_check.gate_gradcheck({"a": {"rel_err": 0.051}})["ok"]
    assert gpu_check.gate_gradcheck({"a": {"rel_err": 0.049}})["ok"]


@pytest.mark.parametrize("value", [math.nan, math.inf, 0.0, None])
def test_a_non_finite_or_missing_timing_fails_the_benchmark(value):
    configs = [{"name": "paper_default", "fwd_ms": 4.0, "fwdbwd_ms": value}]
    assert not gpu_check.gate_bench(configs)
    assert not gpu_check.gate_bench([])


def test_a_nan_pose_fails_its_image():
    gpu = _results(AZ)
    gpu["car/03"]["R"] = np.full((3, 3), math.nan).tolist()
    rows = {r["name"]: r for r in gpu_check.compare_inference(gpu, _results(AZ))["images"]}
    assert not rows["car/03"]["agree"] and math.isnan(rows["car/03"]["pose_diff_deg"])
    assert sum(r["agree"] for r in rows.values()) == 9


@pytest.mark.parametrize("step", gpu_check.STEPS)
def test_a_skipped_step_fails_unless_a_flag_says_it_was_meant(step):
    report = clean_report()
    report[step] = {"ok": None, "skipped": True}
    ok, failures = gpu_check.verdict(report)
    assert not ok and failures == [f"{step}: skipped without a flag saying so"]
    assert gpu_check.verdict(report, frozenset({step})) == (True, [])


@pytest.mark.parametrize("step", gpu_check.STEPS)
def test_a_step_without_a_verdict_or_missing_fails(step):
    for broken in ({"ok": None}, {"ok": 1}, None):  # only ok is True passes
        report = clean_report()
        if broken is None:
            del report[step]
        else:
            report[step] = broken
        assert not gpu_check.verdict(report)[0], (step, broken)


def test_poses_apart_by_more_than_two_degrees_on_two_images_of_ten_fail_the_agreement():
    cpu = {k: a + math.radians(0.5) for k, a in AZ.items()}
    cpu["car/01"] = AZ["car/01"] + math.radians(2.5)
    one = gpu_check.compare_inference(_results(AZ), _results(cpu))
    assert one["agree_share"] == 0.9 and one["ok"]  # 9 of 10: exactly the 90 % needed
    cpu["car/07"] = AZ["car/07"] - math.radians(3.0)
    two = gpu_check.compare_inference(_results(AZ), _results(cpu))
    assert two["agree_share"] == 0.8 and not two["ok"]
    assert {r["name"] for r in two["images"] if not r["agree"]} == {"car/01", "car/07"}
    # float32 rotations: the angle is good to ~1e-4 degrees
    assert abs(next(r for r in two["images"] if r["name"] == "car/07")["pose_diff_deg"] - 3.0) < 1e-3
    report = clean_report()
    report["inference"] = two
    assert gpu_check.verdict(report) == (False, ["inference: gate failed"])


def test_another_class_a_failed_or_a_missing_image_disagrees():
    cpu = _results(AZ)
    cpu["car/02"]["category"] = "bus"
    cpu["car/04"] = {"status": "failed", "name": "car/04", "error": "boom"}
    del cpu["car/06"]
    rows = {r["name"]: r for r in gpu_check.compare_inference(_results(AZ), cpu)["images"]}
    assert len(rows) == 10 and {n for n, r in rows.items() if not r["agree"]} == {"car/02", "car/04", "car/06"}
    assert gpu_check.compare_inference({}, {})["ok"] is False  # no images: nothing proven


def test_the_table_shows_both_devices_per_config_and_the_agreement():
    report = copy.deepcopy(clean_report())
    report["inference_cpu"] = {"seconds_per_image": 1.5}
    report["inference_gpu"] = {"seconds_per_image": 0.25}
    text = gpu_check.table(report)
    row = next(line for line in text.splitlines() if "paper_default fwd+bwd" in line)
    assert row.split()[-2:] == ["90.0", "9.0"]  # CPU, then GPU
    assert "1.50" in text and "0.25" in text and "10 of 10 images" in text

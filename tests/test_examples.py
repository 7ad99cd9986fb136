"""Every script in examples/ runs at its small size, and the numbers it prints keep the bounds its
math gives (a finite difference for the silhouette gradients, convergence and the direction of the
soft raster's bias for the fits, convex combinations for the rendered features, ranges for an
inference, and a fit closer to its CAD models than the undeformed template)."""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run_example(name: str, out: Path, *extra: str) -> dict:
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    numbers = module.main(["--small", "--out", str(out), *extra])
    assert (out / f"{name}.png").stat().st_size > 1000
    return numbers


def test_every_example_has_a_smoke_test():
    tested = {"silhouette_gradients", "silhouette_fit", "trained_features", "infer_one_image", "fit_cad"}
    assert {p.stem for p in EXAMPLES.glob("*.py") if not p.stem.startswith("_")} == tested


def test_silhouette_gradients_mitsuba_matches_the_finite_difference(tmp_path):
    res = run_example("silhouette_gradients", tmp_path)
    for name, row in res["rows"].items():
        # the target lies at +x and +z: moving towards it lowers the IoU loss
        assert row["fd"] < 0, name
        assert abs(row["mitsuba"] - row["fd"]) <= max(0.05 * abs(row["fd"]), 3 * row["mitsuba_se"]), (name, row)
        assert math.isfinite(row["raster"])
    assert -1 <= res["per_vertex_cosine"] <= 1


def test_silhouette_fit_converges_with_mitsuba_and_the_soft_raster_settles_farther(tmp_path):
    res = run_example("silhouette_fit", tmp_path)
    m, r = res["fits"]["mitsuba"], res["fits"]["raster"]
    assert m["translation_error"] < 0.5 * m["translation_error_start"]
    assert abs(m["scale_error"]) < 0.5 * abs(1.0 - res["s_true"])
    # the soft outline is wider than the object: its fit moves away from the camera, or shrinks
    assert r["translation_error_along_view"] < 0
    assert r["scale"] < res["s_true"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    import argparse
    import sys

    sys.path.insert(0, str(EXAMPLES))
    from _tiny_run import trained_run

    out = tmp_path_factory.mktemp("examples")
    return trained_run(argparse.Namespace(run=None, out=out, seed=0))


def test_trained_features_are_convex_combinations_of_unit_texels(tmp_path, tiny_run):
    res = run_example("trained_features", tmp_path, "--run", str(tiny_run))
    for view in res["views"]:
        assert view["pixels"] > 0
        assert view["max_feature_norm"] <= 1 + 1e-4
        assert view["max_alpha_sum_error"] < 1e-5
        assert sum(view["mean_alpha"]) == pytest.approx(1, abs=1e-4)
        assert all(0 <= a <= 1 for a in view["mean_alpha"])


def test_infer_one_image_gives_a_prediction_in_range(tmp_path, tiny_run):
    res = run_example("infer_one_image", tmp_path, "--run", str(tiny_run))
    assert res["category"] in ("car", "aeroplane")
    assert 0 <= res["pose_error_deg"] <= 180
    assert 0 <= res["amodal_iou"] <= 1
    assert 0 <= res["loss"] <= 2  # 1 - mean of per-pixel scores in [-1, 1]


def test_fit_cad_comes_closer_than_the_undeformed_template(tmp_path):
    res = run_example("fit_cad", tmp_path)
    for m in res["models"]:
        assert m["chamfer_rel"] < 0.6 * m["template_chamfer_rel"], m
        assert m["flipped_faces"] >= 0

"""examples/silhouette_gradients.py and silhouette_fit.py at their small size: Mitsuba's gradient
within 5 % (or 3 standard errors) of the finite difference, the fit's convergence, and the
direction of the soft raster's bias; every example has a smoke test in tests/test_example_*.py."""
from __future__ import annotations

import math

from _examples import EXAMPLES, run_example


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



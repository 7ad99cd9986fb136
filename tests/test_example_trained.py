"""examples/trained_features.py and infer_one_image.py on a tiny trained run: the rendered features
are convex combinations of unit texels, the view coefficients sum to 1, an inference's numbers lie
in their ranges."""
from __future__ import annotations

from pathlib import Path

import pytest
from _examples import EXAMPLES, run_example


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



"""Evaluation metrics and tables against hand-computed cases."""
import json
import math

import numpy as np
import pytest

from ntdm.camera import pose_rotation, rot_x
from ntdm.evaluation import ImageScore, mask_iou, pose_errors, summarize, summarize_by_category, summarize_by_split
from ntdm.evaluation.tables import MISSING, ablation_table, nuisance_table, occlusion_table, write_metrics

import torch


def test_identity_pose_has_zero_error():
    R = pose_rotation(torch.tensor(0.7), torch.tensor(0.2), torch.tensor(-0.3)).numpy()
    assert pose_errors(R[None], R[None])[0] == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("deg", [30.0, 10.0, 123.0])
def test_known_rotation_gives_its_angle(deg):
    R_gt = pose_rotation(*torch.tensor([1.1, -0.4, 0.5], dtype=torch.float64))
    R_pred = rot_x(torch.tensor(math.radians(deg), dtype=torch.float64)) @ R_gt
    assert pose_errors(R_pred.numpy()[None], R_gt.numpy()[None])[0] == pytest.approx(math.radians(deg), abs=1e-7)


def test_nan_prediction_counts_as_pi():
    R = np.eye(3)[None]
    assert pose_errors(np.full((1, 3, 3), np.nan), R)[0] == pytest.approx(math.pi)


def test_iou_of_known_masks():
    a = np.zeros((4, 4), bool)
    b = np.zeros((4, 4), bool)
    a[0:2, 0:2] = True  # 4 pixels
    b[0:2, 1:3] = True  # 4 pixels, 2 shared
    assert mask_iou(a, b) == pytest.approx(2 / 6)
    assert mask_iou(a, a) == 1.0
    assert mask_iou(np.zeros((3, 3), bool), np.zeros((3, 3), bool)) == 1.0
    with pytest.raises(ValueError, match="shape"):
        mask_iou(a, np.zeros((3, 3), bool))


def test_summary_accuracies_median_and_weighting():
    errs_deg = [5.0, 20.0, 40.0, 100.0]  # < pi/18: 1, < pi/6: 2
    scores = [ImageScore(f"i{k}", "L0", "car" if k < 3 else "bus", math.radians(e), amodal_iou=0.5 + 0.1 * k,
                         correct=k != 2) for k, e in enumerate(errs_deg)]
    m = summarize(scores)
    assert m["acc_pi18"] == pytest.approx(0.25)
    assert m["acc_pi6"] == pytest.approx(0.5)
    assert m["median_deg"] == pytest.approx(30.0)
    assert m["amodal_iou"] == pytest.approx(np.mean([0.5, 0.6, 0.7, 0.8]))
    assert m["cls_acc"] == pytest.approx(0.75)
    assert m["visible_iou"] is None and m["n"] == 4
    per_cat = summarize_by_category(scores)["L0"]
    assert per_cat["car"]["n"] == 3 and per_cat["bus"]["acc_pi6"] == 0.0
    # the mean over categories is weighted by image count: (3 * 2/3 + 1 * 0) / 4
    assert per_cat["mean"]["acc_pi6"] == pytest.approx((3 * (2 / 3) + 0.0) / 4)


def test_nan_error_in_summary_is_a_failure():
    m = summarize([ImageScore("a", "L1", "car", float("nan")), ImageScore("b", "L1", "car", 0.0)])
    assert m["acc_pi6"] == 0.5 and m["median_deg"] == pytest.approx(90.0)


def test_tables_layout_and_missing_cells(tmp_path):
    scores = [ImageScore("a", "L0", "car", 0.01, amodal_iou=0.9, correct=True),
              ImageScore("b", "L2", "car", 1.0, amodal_iou=0.5, correct=False)]
    metrics = {"NTDM": summarize_by_split(scores),
               "Res-Pose": summarize_by_split([ImageScore("a", "L0", "car", 0.2)])}
    t1 = occlusion_table(metrics)
    header, _, ntdm, res = t1.splitlines()[:4]
    assert header.startswith("| Method | Pose Acc π/6 L0 | Pose Acc π/6 L2 |")
    assert ntdm.split(" | ")[1:3] == ["100.0", "0.0"]
    assert res.count(MISSING) == 6  # no L2 at all, no IoU and no class on L0
    assert nuisance_table(metrics) == ""
    t3 = ablation_table(metrics, "L0")
    assert "| Res-Pose | 100.0 | 0.0 |" in t3
    paths = write_metrics(tmp_path, metrics, {"seed": 0})
    back = json.loads(paths["metrics"].read_text())
    assert set(back["NTDM"]["L0"]) >= {"acc_pi6", "acc_pi18", "median_deg", "amodal_iou", "cls_acc", "n"}
    assert back["NTDM"]["L2"]["acc_pi6"] == 0.0 and back["Res-Pose"]["L0"]["cls_acc"] is None


def test_nuisance_table_blocks_and_mean():
    metrics = {"NTDM": summarize_by_split([ImageScore("a", "pose", "car", 0.01, amodal_iou=0.8, correct=True),
                                           ImageScore("b", "weather", "car", 1.0, amodal_iou=0.4, correct=False)]),
               "Res-Class": summarize_by_split([ImageScore("a", "pose", "car", float("nan"), correct=True),
                                                ImageScore("b", "weather", "car", float("nan"), correct=True)])}
    blocks = nuisance_table(metrics).split("\n\n")
    assert [b.splitlines()[0].split(" | ")[0] for b in blocks] == ["| Pose Acc π/6", "| Pose Acc π/18",
                                                                 "| Amodal IoU", "| Cls Acc"]
    # columns in Table 2's order (pose before weather), then the mean of the two
    assert blocks[0].splitlines()[0] == "| Pose Acc π/6 | pose | weather | mean |"
    assert "| NTDM | 100.0 | 0.0 | 50.0 |" in blocks[0]
    assert "| NTDM | 80.0 | 40.0 | 60.0 |" in blocks[2]
    assert "| Res-Class | ✗ | ✗ | ✗ |" in blocks[2]  # no masks: no cell and no mean
    assert "| Res-Class | 100.0 | 100.0 | 100.0 |" in blocks[3]


def test_plots_are_written(tmp_path):
    from ntdm.evaluation.plots import plot_nuisances, plot_occlusion

    metrics = {"NTDM": summarize_by_split([ImageScore("a", "L0", "car", 0.01), ImageScore("b", "L1", "car", 0.3),
                                           ImageScore("c", "texture", "car", 0.1)])}
    p = plot_occlusion(metrics, tmp_path / "occ.png")
    q = plot_nuisances(metrics, tmp_path / "nuis.png")
    assert p.stat().st_size > 1000 and q.stat().st_size > 1000


def test_time_per_image_is_the_median_and_reaches_the_table3_layout():
    from ntdm.evaluation.metrics import ImageScore, summarize
    from ntdm.evaluation.tables import ablation_table

    scores = [ImageScore(f"i{k}", "L0", "car", 0.0, time_s=t) for k, t in enumerate((1.0, 2.0, 10.0))]
    m = summarize(scores)
    assert m["s_per_image"] == 2.0
    assert summarize([ImageScore("a", "L0", "car", 0.0)])["s_per_image"] is None
    table = ablation_table({"NTDM": {"L0": m}, "untimed": {"L0": summarize([ImageScore("a", "L0", "car", 0.0)])}})
    assert "| NTDM | 100.0 | 100.0 | ✗ | ✗ | 0.0 | 2.00 | 3 |" in table
    assert "| untimed | 100.0 | 100.0 | ✗ | ✗ | 0.0 | ✗ | 1 |" in table

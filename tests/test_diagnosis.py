"""ntdm.evaluation.diagnosis on hand-made results: known area ratios, margins and deciding stages."""
import numpy as np
import pytest
import torch

from ntdm.evaluation.diagnosis import diagnose_result, summarize, table
from ntdm.io import write_png


def _result(tmp_path, name, predicted, losses, init_losses, pruned, mask, costs=None, shared=None):
    path = tmp_path / f"{name}.png"
    write_png(path, mask.astype(np.uint8) * 255)
    r = {"name": name, "subset": "L3", "category": predicted, "losses": losses, "init_losses": init_losses,
         "pruned": pruned, "amodal_mask": str(path), "category_shared_pose": shared or predicted}
    if costs is not None:
        r["coverage_costs"] = costs
    return r


def _item(category, mask):
    return {"category": category, "amodal_mask": torch.from_numpy(mask)}


def test_a_search_decision_reports_its_margin_and_the_swelling(tmp_path):
    gt = np.zeros((10, 10), bool)
    gt[2:4, 2:7] = True  # 10 pixels
    pred = np.zeros((10, 10), bool)
    pred[2:6, 2:7] = True  # 20 pixels
    r = _result(tmp_path, "a", "car", {"car": 0.30}, {"car": 0.40, "aeroplane": 0.43}, ["aeroplane"], pred,
                costs={"car": 0.02, "aeroplane": 0.0}, shared="aeroplane")
    d = diagnose_result(r, _item("aeroplane", gt))
    assert d.decided_by == "search" and not d.correct and d.shared_pose_correct
    assert d.margin == pytest.approx(0.43 - 0.42)  # coverage costs charged as the search compared them
    assert d.area_ratio == pytest.approx(2.0)


def test_a_fit_decision_compares_final_losses(tmp_path):
    mask = np.ones((4, 4), bool)
    r = _result(tmp_path, "b", "car", {"car": 0.2, "aeroplane": 0.25}, {"car": 0.3, "aeroplane": 0.3}, [], mask)
    d = diagnose_result(r, _item("car", mask))
    assert d.decided_by == "fit" and d.correct and d.margin == pytest.approx(0.0) and d.area_ratio == 1.0
    d = diagnose_result(r, _item("aeroplane", mask))
    assert not d.correct and d.margin == pytest.approx(0.05)


def test_summary_counts_swelling_and_wrong_classes(tmp_path):
    gt = np.zeros((10, 10), bool)
    gt[0:2, 0:5] = True  # 10 pixels
    diags = []
    for k, (rows, true) in enumerate([(2, "car"), (3, "car"), (4, "aeroplane"), (5, "aeroplane")]):
        pred = np.zeros((10, 10), bool)
        pred[0:rows, 0:5] = True  # area ratios 1, 1.5, 2, 2.5
        r = _result(tmp_path, f"i{k}", "car", {"car": 0.2}, {"car": 0.3, "aeroplane": 0.35}, ["aeroplane"], pred)
        diags.append(diagnose_result(r, _item(true, gt)))
    rows = {(r["subset"], r["category"]): r for r in summarize(diags, {("L3", "car"): 1})}
    allr = rows[("L3", "all")]
    assert allr["n"] == 4 and allr["failed"] == 1 and allr["median_area_ratio"] == pytest.approx(1.75)
    assert allr["area_over_1.5x"] == 2 and allr["area_over_2x"] == 1
    assert allr["wrong_class"] == 2 and allr["wrong_by_search"] == 2 and allr["wrong_to"] == {"car": 2}
    assert allr["median_wrong_margin"] == pytest.approx(0.05)
    assert rows[("L3", "car")]["wrong_class"] == 0 and rows[("L3", "car")]["failed"] == 1
    assert "| L3 | all | 4 | 1 | 1.75 | 2 | 1 | 2 (2 / 0) |" in table(list(rows.values()))

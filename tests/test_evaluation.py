"""Evaluation metrics and tables against hand-computed cases."""
import json
import math

import numpy as np
import pytest
import torch

from ntdm.camera import pose_rotation, rot_x
from ntdm.evaluation import ImageScore, mask_iou, pose_errors, summarize, summarize_by_category, summarize_by_split
from ntdm.evaluation.tables import MISSING, ablation_table, nuisance_table, occlusion_table, write_metrics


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
    assert header.endswith("| n L0 | n L2 |")
    # 1 of 1 and 0 of 1 with their Wilson intervals: (1 + z^2/2 -+ z^2/2) / (1 + z^2) = [0.207, 1]
    assert ntdm.split(" | ")[1:3] == ["100.0 [20.7, 100.0]", "0.0 [0.0, 79.3]"]
    assert ntdm.endswith("| 1 | 1 |")
    assert res.count(MISSING) == 6  # no L2 at all, no IoU and no class on L0
    assert res.endswith("| 1 | 0 |")  # no L2 image
    assert nuisance_table(metrics) == ""
    t3 = ablation_table(metrics, "L0")
    # error 0.2 rad = 11.5 degrees: within pi/6, not pi/18; the median of one image is itself
    assert "| Res-Pose | 100.0 [20.7, 100.0] | 0.0 [0.0, 79.3] | ✗ | ✗ | 11.5 [11.5, 11.5] |" in t3
    paths = write_metrics(tmp_path, metrics, {"seed": 0})
    back = json.loads(paths["metrics"].read_text())
    assert set(back["NTDM"]["L0"]) >= {"acc_pi6", "acc_pi18", "median_deg", "amodal_iou", "cls_acc", "n"}
    assert back["NTDM"]["L2"]["acc_pi6"] == 0.0 and back["Res-Pose"]["L0"]["cls_acc"] is None


def test_nuisance_table_blocks_and_mean():
    metrics = {"NTDM": summarize_by_split([ImageScore("a", "pose", "car", 0.01, amodal_iou=0.8, correct=True),
                                           ImageScore("b", "weather", "car", 1.0, amodal_iou=0.4, correct=False)]),
               "Res-Class": summarize_by_split([ImageScore("a", "pose", "car", float("nan"), correct=True),
                                                ImageScore("b", "weather", "car", float("nan"), correct=True)])}
    blocks = nuisance_table(metrics).split("\n\n")[:-1]  # the last one: the note
    assert [b.splitlines()[0].split(" | ")[0] for b in blocks] == ["| Pose Acc π/6", "| Pose Acc π/18",
                                                                 "| Amodal IoU", "| Cls Acc", "| n"]
    # columns in Table 2's order (pose before weather), then the mean of the two
    assert blocks[0].splitlines()[0] == "| Pose Acc π/6 | pose | weather | mean |"
    assert "| NTDM | 100.0 [20.7, 100.0] | 0.0 [0.0, 79.3] | 50.0 |" in blocks[0]
    assert "| NTDM | 80.0 [80.0, 80.0] | 40.0 [40.0, 40.0] | 60.0 |" in blocks[2]  # one image: a point
    assert "| Res-Class | ✗ | ✗ | ✗ |" in blocks[2]  # no masks: no cell and no mean
    assert "| Res-Class | 100.0 [20.7, 100.0] | 100.0 [20.7, 100.0] | 100.0 |" in blocks[3]
    assert "| NTDM | 1 | 1 |" in blocks[4]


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
    assert "| NTDM | 100.0 [43.9, 100.0] | 100.0 [43.9, 100.0] | ✗ | ✗ | 0.0 [0.0, 0.0] | 2.00 | 3 |" in table
    assert "| untimed | 100.0 [20.7, 100.0] | 100.0 [20.7, 100.0] | ✗ | ✗ | 0.0 [0.0, 0.0] | ✗ | 1 |" in table


def test_a_failed_image_counts_as_pi_misclassified_and_iou_zero():
    ok = ImageScore("a", "L0", "car", 0.0, amodal_iou=1.0, visible_iou=1.0, correct=True, skipped_steps=2)
    bad = ImageScore.failure("b", "L0", "car")
    assert (bad.pose_error, bad.amodal_iou, bad.visible_iou, bad.correct) == (math.pi, 0.0, 0.0, False) and bad.failed
    m = summarize([ok, bad])
    assert (m["acc_pi6"], m["acc_pi18"], m["cls_acc"], m["amodal_iou"], m["visible_iou"]) == (0.5, 0.5, 0.5, 0.5, 0.5)
    assert m["median_deg"] == pytest.approx(90.0)  # the median of 0 and 180 degrees
    assert m["n"] == 2 and m["n_failed"] == 1 and m["skipped_steps"] == 2
    # a method without masks or classes fails only in what it predicts
    pose_only = ImageScore.failure("b", "L0", "car", classifies=False, amodal=False, visible=False)
    assert pose_only.correct is None and pose_only.amodal_iou is None and pose_only.pose_error == math.pi


def _rotated(deg: float, R_gt: np.ndarray) -> np.ndarray:
    return (rot_x(torch.tensor(math.radians(deg), dtype=torch.float64)).numpy() @ R_gt)


def test_evaluate_hand_built_results_against_hand_computed_metrics(tmp_path):
    """Five images of two categories with known predictions: two right classes, one wrong, two
    failed images (one with a corrupt image file, one with a corrupt annotation), an old JSON
    without ``status``. Every metric, interval, count and table cell is computed by hand."""
    from _tiny_data import TinyImage, write_tiny_dataset

    from ntdm.evaluation.intervals import wilson
    from ntdm.evaluation.run import evaluate_runs
    from ntdm.export.results import result_path, write_failure
    from ntdm.io import write_json, write_png

    H, W = 8, 8
    cols = np.arange(W)[None].repeat(H, 0)
    left_half, left_quarter, everything = cols < 4, cols < 2, np.ones((H, W), bool)
    occ = np.zeros((H, W), bool)
    occ[:4] = True  # covers the top half of c0's object
    images = [TinyImage("car", "c0", occluder=occ), TinyImage("car", "c1", azimuth=2.0), TinyImage("car", "c2"),
              TinyImage("aeroplane", "a0", azimuth=4.0, elevation=-0.3), TinyImage("aeroplane", "a1")]
    data = write_tiny_dataset(tmp_path / "data", "val", images, (H, W))
    infer = tmp_path / "infer"
    # (image, pose error in degrees, predicted class, predicted amodal = visible mask, skipped steps)
    predictions = [(images[0], 5.0, "car", left_half, {"car": 2, "aeroplane": 1}),
                   (images[1], 20.0, "aeroplane", left_quarter, {"car": 0}),
                   (images[3], 100.0, "aeroplane", everything, None)]
    for k, (im, deg, cat, amodal, skipped) in enumerate(predictions):
        path = result_path(infer, "L0", im.name)
        stem = path.with_suffix("").name
        write_png(path.parent / f"{stem}_amodal.png", amodal)
        visible = amodal & ~occ if im.occluder is not None else amodal
        write_png(path.parent / f"{stem}_visible.png", visible)
        R_gt = pose_rotation(*torch.tensor([im.azimuth, im.elevation, im.theta], dtype=torch.float64)).numpy()
        rec = {"format_version": 1, "status": "ok", "name": im.name, "subset": "L0", "category": cat,
               "R": _rotated(deg, R_gt).tolist(), "amodal_mask": f"{stem}_amodal.png",
               "visible_mask": f"{stem}_visible.png", "time_s": 1.0 + k}
        if skipped is not None:
            rec["skipped_steps"] = skipped
        if k == 1:
            del rec["status"]  # written before the field existed: a successful result
        write_json(path, rec)
    (data / "val" / "images" / "car" / "c2.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    write_failure(infer, "car/c2", "L0", ValueError("cannot decode the image"), "raster", 0)
    (data / "val" / "annotations" / "aeroplane" / "a1.npz").write_bytes(b"not a zip")
    write_failure(infer, "aeroplane/a1", "L0", RuntimeError("boom"), "raster", 0)

    res_class = [ImageScore(im.name, "L0", im.category, None, correct=True) for im in images]
    metrics = evaluate_runs({"NTDM": infer, "NTDM again": infer}, data, tmp_path / "eval", split="val",
                            extra={"Res-Class": res_class})
    m = metrics["NTDM"]["L0"]
    # errors 5, 20, 100, 180, 180 degrees; classes right, wrong, right, wrong, wrong; amodal IoU
    # 1 (= GT), 2/4 (left quarter of the left half), 4/8 (everything vs the left half), 0, 0;
    # visible IoU the same (c0's visible prediction is the GT visible region)
    assert (m["n"], m["n_failed"], m["skipped_steps"]) == (5, 2, 3)
    assert m["acc_pi18"] == pytest.approx(1 / 5) and m["acc_pi6"] == pytest.approx(2 / 5)
    assert m["median_deg"] == pytest.approx(100.0, abs=1e-4)  # the ground truth reads back as float32
    assert m["cls_acc"] == pytest.approx(2 / 5)
    assert m["amodal_iou"] == pytest.approx(2.0 / 5) and m["visible_iou"] == pytest.approx(2.0 / 5)
    assert m["acc_pi6_ci"] == pytest.approx(list(wilson(2, 5)))
    assert m["acc_pi18_ci"] == pytest.approx(list(wilson(1, 5)))
    assert m["cls_acc_ci"] == pytest.approx(list(wilson(2, 5)))
    lo, hi = m["amodal_iou_ci"]
    assert 0.0 <= lo < 0.4 < hi <= 1.0
    assert m["s_per_image"] == 2.0  # the failed images are not timed
    per_cat = json.loads((tmp_path / "eval" / "metrics_per_category.json").read_text())["NTDM"]["L0"]
    assert per_cat["car"]["acc_pi6"] == pytest.approx(2 / 3) and per_cat["car"]["n_failed"] == 1
    assert per_cat["aeroplane"]["acc_pi6"] == 0.0 and per_cat["aeroplane"]["cls_acc"] == 0.5

    # paired: a method against itself differs by exactly 0 on every image
    same = metrics["NTDM again"]["L0"]["paired"]
    assert same["reference"] == "NTDM"
    for key in ("acc_pi6", "acc_pi18", "cls_acc", "amodal_iou"):
        assert same[key]["n"] == 5 and same[key]["diff"] == 0.0 and same[key]["ci"] == [0.0, 0.0], key
    assert same["cls_acc"]["better"] == same["cls_acc"]["worse"] == 0 and same["cls_acc"]["p_mcnemar"] == 1.0
    # against a classifier right on all five: NTDM is worse on 3 images, better on none
    cls = metrics["Res-Class"]["L0"]["paired"]
    assert set(cls) == {"reference", "cls_acc"}  # Res-Class has no pose and no masks
    assert cls["cls_acc"]["diff"] == pytest.approx(-0.6)
    assert (cls["cls_acc"]["better"], cls["cls_acc"]["worse"]) == (0, 3)
    assert cls["cls_acc"]["p_mcnemar"] == pytest.approx(0.25)  # 2 * (1/2)^3

    tables = (tmp_path / "eval" / "tables.md").read_text()
    row = next(line for line in tables.splitlines() if line.startswith("| NTDM |"))
    assert row.startswith("| NTDM | 40.0 [11.8, 76.9] | 20.0 [3.6, 62.4] | 40.0 [")
    assert row.endswith("| 5 (2 failed, 3 NaN steps skipped) |")
    # every resample's difference is <= 0; one with none of the 3 discordant images has
    # probability (2/5)^5 = 1 % < 2.5 %, so the upper end is below 0 too
    lo, hi = cls["cls_acc"]["ci"]
    assert -1.0 <= lo <= -0.6 <= hi < 0.0
    assert f"| Res-Class | -60.0 [{100 * lo:+.1f}, {100 * hi:+.1f}] (0/3, p=0.250) |" in tables
    per_image = json.loads((tmp_path / "eval" / "per_image.json").read_text())
    assert sorted((r["name"], r["failed"]) for r in per_image["NTDM"]) == [
        ("aeroplane/a0", False), ("aeroplane/a1", True), ("car/c0", False), ("car/c1", False), ("car/c2", True)]


def test_compare_runs_reports_images_failed_in_both_runs_apart(tmp_path):
    """compare_runs (``ntdm compare-runs``): same class and pose within --deg agree; an image failed
    or missing in one run disagrees (no pose to compare); failed in both is not an agreement but
    counted apart (``both_failed``), in ``n``; counts of the failed and missing per run; an image
    of a subset only one run holds is not compared."""
    from ntdm.evaluation.compare import agreement_table, compare_runs
    from ntdm.export.results import result_path, write_failure
    from ntdm.io import write_json

    R0 = np.eye(3)

    def ok(run, name, deg, cat="car", subset="L0"):
        write_json(result_path(run, subset, name), {"format_version": 1, "status": "ok", "name": name,
                                                    "subset": subset, "category": cat,
                                                    "R": _rotated(deg, R0).tolist(), "amodal_mask": "x.png",
                                                    "time_s": 1.0})

    a, b = tmp_path / "a", tmp_path / "b"
    ok(a, "car/i0", 0.0), ok(b, "car/i0", 1.0)               # agree (1 degree)
    ok(a, "car/i1", 0.0), ok(b, "car/i1", 3.0)               # pose apart
    ok(a, "car/i2", 0.0), ok(b, "car/i2", 0.0, "aeroplane")  # class apart
    ok(a, "car/i3", 0.0)
    write_failure(b, "car/i3", "L0", RuntimeError("boom"), "raster", 0)  # failed in b only
    for run in (a, b):
        write_failure(run, "car/i4", "L0", RuntimeError("boom"), "raster", 0)  # failed in both
    ok(b, "car/i5", 0.0)                                      # no result in a: missing there
    ok(a, "car/i6", 0.0, subset="L1")                         # a subset b does not hold
    res = compare_runs(a, b, deg=2.0)
    rows = {r["name"]: r for r in res["images"]}
    assert {n: r["agree"] for n, r in rows.items()} == {"car/i0": True, "car/i1": False, "car/i2": False,
                                                        "car/i3": False, "car/i4": False, "car/i5": False}
    assert [n for n, r in rows.items() if r["both_failed"]] == ["car/i4"]
    m = res["subsets"]["all"]
    assert m["n"] == 6 and m["agree"] == pytest.approx(1 / 6) and m["both_failed"] == 1
    assert (m["failed_a"], m["failed_b"], m["missing_a"], m["missing_b"]) == (2, 2, 1, 0)
    assert rows["car/i0"]["pose_gap_deg"] == pytest.approx(1.0, abs=1e-6)
    assert rows["car/i3"]["pose_gap_deg"] is None and rows["car/i4"]["pose_gap_deg"] is None
    assert m["median_gap_deg"] == pytest.approx(1.0, abs=1e-6)  # of the images with two poses: 1, 3, 0
    assert set(res["subsets"]) == {"L0", "all"}
    assert "| all | 6 | 16.7 % | 33.3 % | 1 | 2 (1) / 2 (0) | 1.00 |" in agreement_table(res)  # i1 has the class


def test_a_run_answers_for_the_categories_and_subsets_its_stage_record_names(tmp_path):
    """run_coverage / score_run: an `ntdm infer --categories car` folder (stage record) with one of
    two car images done answers for both car images and no aeroplane; without the record, for
    every image of the subsets that hold results."""
    from _tiny_data import TinyImage, write_tiny_dataset

    from ntdm.evaluation.run import Coverage, run_coverage, score_run
    from ntdm.export.results import result_path
    from ntdm.fingerprint import Stage
    from ntdm.io import write_json, write_png

    images = [TinyImage("car", "c0"), TinyImage("car", "c1"), TinyImage("aeroplane", "a0")]
    data = write_tiny_dataset(tmp_path / "data", "val", images)

    def one_result(infer):
        path = result_path(infer, "L0", "car/c0")
        write_png(path.parent / "c0_amodal.png", np.ones((8, 8), bool))
        write_json(path, {"format_version": 1, "status": "ok", "name": "car/c0", "subset": "L0", "category": "car",
                          "R": np.eye(3).tolist(), "amodal_mask": "c0_amodal.png"})

    bare = tmp_path / "bare"
    one_result(bare)
    scores, record = score_run(bare, data, "val")
    assert record["source"] == "results" and record["categories"] is None
    assert sorted((s.name, s.missing) for s in scores) == [("aeroplane/a0", True), ("car/c0", False),
                                                          ("car/c1", True)]

    # `ntdm infer` writes the record as it starts; the subset folders it owns are the subsets
    Stage(tmp_path / "two", "infer", {"split": "val", "categories": None}, owned=("L0", "L2", "summary*.json")).begin()
    assert run_coverage(tmp_path / "two", [], "val") == Coverage("val", ("L0", "L2"), None, "stage record")
    infer = tmp_path / "infer"
    Stage(infer, "infer", {"split": "val", "categories": ["car"]}, owned=("L0", "summary*.json")).begin()
    one_result(infer)
    scores, record = score_run(infer, data, "val")
    assert sorted((s.name, s.missing, s.failed) for s in scores) == [("car/c0", False, False), ("car/c1", True, True)]
    assert record["missing"] == {"L0": 1} and not record["partial"]
    missing = next(s for s in scores if s.missing)
    assert (missing.pose_error, missing.correct, missing.amodal_iou) == (math.pi, False, 0.0)
    scores, record = score_run(infer, data, "val", allow_partial=True)
    assert [s.name for s in scores] == ["car/c0"] and record["partial"] and record["missing"] == {"L0": 1}
    with pytest.raises(ValueError, match=r"results of split 'val' \(its stage record\), evaluated against split "
                                         r"'test': pass --split val"):
        run_coverage(infer, [], "test")


def test_flip_margins_and_amodal_area_count_the_failed_and_missing_images_as_the_evaluation(tmp_path):
    """scripts/flip_margins.sweep and scripts/amodal_area.area_ratios score every image a run
    covers, as score_run does: of three car images, one right, one failed, one without a result,
    all three are in n; the failed and missing are wrong (no pose, no mask: ratio 0, predicted
    None) and none is a mirror."""
    from _scripts import load_script
    from _tiny_data import TinyImage, write_tiny_dataset

    from ntdm.camera import pose_rotation
    from ntdm.evaluation.run import score_run
    from ntdm.export.results import result_path, write_failure
    from ntdm.io import write_json, write_png

    images = [TinyImage("car", f"c{i}") for i in range(3)]
    data = write_tiny_dataset(tmp_path / "data", "val", images)
    infer = tmp_path / "infer"
    truth = [images[0].azimuth, images[0].elevation, images[0].theta, 5.0]
    path = result_path(infer, "L0", "car/c0")
    write_png(path.parent / "c0_amodal.png", np.ones((8, 8), bool))  # 64 px against the truth's 32
    write_json(path, {"format_version": 1, "status": "ok", "name": "car/c0", "subset": "L0", "category": "car",
                      "R": pose_rotation(*truth[:3]).double().numpy().tolist(), "amodal_mask": "c0_amodal.png",
                      "starts": {"car": [{"loss": 0.5, "flip": False, "result": truth, "chosen": True}]}})
    write_failure(infer, "car/c1", "L0", RuntimeError("boom"), "raster", 0)
    scores, _ = score_run(infer, data, "val")
    assert len(scores) == 3 and sum(s.correct for s in scores) == 1

    fm = load_script("flip_margins")
    row = fm.sweep(infer, data, "val", [0.0, 0.01])["levels"]["L0"]
    assert (row["n"], row["failed"], row["missing"]) == (3, 1, 1)
    assert row["acc"] == [1, 1] and row["flips"] == [0, 0] and row["switched"] == [0, 0]

    area = load_script("amodal_area")
    got = {i["name"]: i for i in area.area_ratios(infer, data, "val")}
    assert {n: (i["ratio"], i["predicted"], i["failed"], i["missing"]) for n, i in got.items()} == {
        "car/c0": (2.0, "car", False, False), "car/c1": (0.0, None, True, False), "car/c2": (0.0, None, False, True)}
    rows = {r["classified"]: r for r in area.summarise(list(got.values()))}
    assert (rows["all"]["n"], rows["all"]["failed"], rows["all"]["median"]) == (3, 2, 0.0)
    assert (rows["wrong"]["n"], rows["wrong"]["failed"], rows["right"]["n"]) == (2, 2, 1)

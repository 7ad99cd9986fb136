"""A miniature end-to-end run of the demo pipeline (tiny data, few steps, two categories, so a
class can be wrong): every stage's output exists, metrics.json agrees with the per-image results
it is computed from, a resumed run does no work again, and a failed image is counted (exit
status 3, pose error pi, misclassified, IoU 0, in the table) and retried by the next run."""
import json
import math
import shutil
from dataclasses import fields

import numpy as np
import pytest
from _demo_settings import TINY
from _scripts import load_script

from ntdm.demo import DemoSettings, run_demo

NTDM, BASE = "NTDM (mitsuba)", "Res-Pose+Class (one network)"  # the default backend and baseline


def cli_args(s: DemoSettings) -> list[str]:
    """``ntdm demo`` flags for the settings of ``s`` that differ from the defaults."""
    out, default = [], DemoSettings()
    for f in fields(DemoSettings):
        v = getattr(s, f.name)
        if v != getattr(default, f.name):
            out += ["--" + f.name.replace("_", "-"), ",".join(v) if isinstance(v, tuple) else str(v)]
    return out


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    return out, run_demo(out, seed=0, settings=TINY, progress=False)


def test_every_stage_writes_its_output(demo):
    out, res = demo
    assert (out / "data" / "manifest.json").exists()
    assert (out / "shapes" / "car" / "model.pt").exists() and (out / "shapes" / "aeroplane" / "model.pt").exists()
    assert (out / "train" / "model.pt").exists()
    jsons = sorted((out / "infer" / "L0").glob("*.json"))
    assert len(jsons) == 4  # 2 test images per category
    for j in jsons:
        rec = json.loads(j.read_text())
        assert rec["status"] == "ok" and rec["category"] in ("car", "aeroplane") and len(rec["R"]) == 3
        for key in ("amodal_mask", "visible_mask", "occlusion_mask", "overlay", "mesh"):
            assert (j.parent / rec[key]).exists(), key
    assert res["failed"] == {}


def test_the_shift_split_is_inferred_and_scored_for_both_methods(demo):
    """The domain-shift split (one image per category here) runs through its own inference stage
    and is scored for NTDM and the baseline on the same images, apart from the test split."""
    out, res = demo
    jsons = sorted((out / "infer_shift" / "L0").glob("*.json"))
    assert len(jsons) == 2 and all(json.loads(j.read_text())["status"] == "ok" for j in jsons)
    metrics = json.loads((out / "shift" / "metrics.json").read_text())
    assert set(metrics) == {NTDM, BASE}
    assert metrics[NTDM]["L0"]["n"] == 2 and metrics[BASE]["L0"]["n"] == 2
    assert res["metrics_shift"][NTDM]["L0"]["n"] == 2
    names = {json.loads(j.read_text())["name"] for j in jsons}
    assert not names & {json.loads(j.read_text())["name"] for j in (out / "infer" / "L0").glob("*.json")}


def _geodesic_deg(R_pred, R_gt) -> float:
    """The rotation angle of R_pred^T R_gt from its trace (not the logm the package uses)."""
    c = (np.trace(np.asarray(R_pred).T @ np.asarray(R_gt)) - 1.0) / 2.0
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def _ground_truth(data, split="test", subset="L0") -> dict:
    from ntdm.data import Pascal3DDataset

    ds = Pascal3DDataset(data, split=split, subset=subset)
    return {ds[k]["name"]: ds[k] for k in range(len(ds))}


def test_metrics_agree_with_the_per_image_results(demo):
    """Every pooled number of NTDM's cell, recomputed here from the per-image JSONs, the mask PNGs
    and the ground truth; the baseline's from its per-image scores; both paired by image."""
    from ntdm.camera import pose_rotation
    from ntdm.evaluation.intervals import wilson
    from ntdm.io import read_mask_png

    out, _ = demo
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {NTDM, BASE} and set(metrics[NTDM]) == {"L0"}
    gt = _ground_truth(out / "data")
    errs, correct, ious = [], [], []
    for j in sorted((out / "infer" / "L0").glob("*.json")):
        rec = json.loads(j.read_text())
        item = gt[rec["name"]]
        R_gt = pose_rotation(item["azimuth"], item["elevation"], item["theta"]).double().numpy()
        errs.append(_geodesic_deg(rec["R"], R_gt))
        correct.append(rec["category"] == item["category"])
        pred, true = read_mask_png(j.parent / rec["amodal_mask"]), item["amodal_mask"].numpy()
        ious.append((pred & true).sum() / (pred | true).sum())
    m = metrics[NTDM]["L0"]
    assert m["n"] == 4 and m["n_failed"] == 0
    k6, k18, kc = sum(e < 30 for e in errs), sum(e < 10 for e in errs), sum(correct)
    assert m["acc_pi6"] == k6 / 4 and m["acc_pi18"] == k18 / 4 and m["cls_acc"] == kc / 4
    assert m["acc_pi6_ci"] == pytest.approx(list(wilson(k6, 4)))
    assert m["cls_acc_ci"] == pytest.approx(list(wilson(kc, 4)))
    assert m["median_deg"] == pytest.approx(float(np.median(errs)), abs=1e-3)
    assert m["amodal_iou"] == pytest.approx(float(np.mean(ious)), abs=1e-6)
    lo, hi = m["amodal_iou_ci"]
    assert min(ious) - 1e-9 <= lo <= m["amodal_iou"] <= hi <= max(ious) + 1e-9
    assert m["skipped_steps"] == 0  # recorded per fit; none on these images

    per_image = json.loads((out / "per_image.json").read_text())
    base = per_image[BASE]
    assert sorted(s["name"] for s in base) == sorted(gt)  # keyed like NTDM's: pairable
    b = metrics[BASE]["L0"]
    assert b["cls_acc"] == sum(s["correct"] for s in base) / 4
    assert b["acc_pi6"] == sum(s["pose_error"] < math.pi / 6 for s in base) / 4
    paired = b["paired"]
    assert paired["reference"] == NTDM
    ntdm_right = {s["name"]: s["correct"] for s in per_image[NTDM]}
    better = sum(ntdm_right[s["name"]] and not s["correct"] for s in base)
    worse = sum(s["correct"] and not ntdm_right[s["name"]] for s in base)
    assert (paired["cls_acc"]["better"], paired["cls_acc"]["worse"]) == (better, worse)
    assert paired["cls_acc"]["diff"] == pytest.approx((better - worse) / 4)
    tables = (out / "tables.md").read_text()
    assert tables.startswith("# Results") and "Paired differences on the same images" in tables
    assert f"| {NTDM} | {100 * m['acc_pi6']:.1f} [{100 * m['acc_pi6_ci'][0]:.1f}, " in tables


def test_masks_are_consistent(demo):
    from ntdm.io import read_mask_png

    out, _ = demo
    j = sorted((out / "infer" / "L0").glob("*.json"))[0]
    rec = json.loads(j.read_text())
    amodal, visible, occl = (read_mask_png(j.parent / rec[k]) for k in ("amodal_mask", "visible_mask", "occlusion_mask"))
    assert not (visible & ~amodal).any()  # visible inside amodal
    assert ((amodal & ~visible) == occl).all()  # occlusion = amodal minus visible


def test_resume_skips_finished_images(demo):
    out, _ = demo
    res = run_demo(out, seed=0, settings=TINY, progress=False)
    summary = json.loads((out / "infer" / "summary.json").read_text())
    assert summary["images_done"] == 0 and summary["images_skipped_existing"] == 4
    assert res["times_s"]["train"] < 5.0  # the trained model was reused


def test_an_unreadable_image_is_counted_exits_3_and_is_retried(demo, tmp_path, monkeypatch):
    """``ntdm demo`` on a copy of the finished run with one test image unreadable (its result
    removed, so that inference meets it again): the others stay, the exit status is 3, the image
    gets a failed JSON, both methods score it as pose error pi and misclassified (NTDM: IoU 0),
    and the tables say so. The next run, the image readable again, tries it again and exits 0."""
    from ntdm.cli import build_parser, main
    from ntdm.data import dataset as dataset_module

    src, _ = demo
    out = tmp_path / "demo"
    shutil.copytree(src, out)
    args = ["demo", "--out", str(out), "--quiet", *cli_args(TINY)]
    cli = build_parser().parse_args(args)
    assert DemoSettings(**{f.name: getattr(cli, f.name) if getattr(cli, f.name) is not None else getattr(TINY, f.name)
                           for f in fields(DemoSettings)}) == TINY  # the same settings as the fixture's run
    target = "aeroplane/aeroplane_test_00000"
    stem = target.replace("/", "_")
    assert (out / "infer" / "L0" / f"{stem}.json").exists()
    for f in (out / "infer" / "L0").glob(f"{stem}*"):
        f.unlink()
    original = dataset_module.Pascal3DDataset.__getitem__

    def unreadable(self, index):
        if self.split == "test" and self.name(index) == target:
            raise ValueError(f"{self.image_path(index)}: cannot decode the image (truncated or corrupt: test)")
        return original(self, index)

    monkeypatch.setattr(dataset_module.Pascal3DDataset, "__getitem__", unreadable)
    assert main(args) == 3
    rec = json.loads((out / "infer" / "L0" / f"{stem}.json").read_text())
    assert rec["status"] == "failed" and rec["name"] == target and rec["error_type"] == "ValueError"
    assert "cannot decode the image" in rec["error"] and rec["backend"] == "mitsuba" and rec["seed"] == 0
    ok = [json.loads(p.read_text()) for p in (out / "infer" / "L0").glob("*.json") if p.stem != stem]
    assert len(ok) == 3 and all(r["status"] == "ok" for r in ok)  # the others were finished
    summary = json.loads((out / "infer" / "summary.json").read_text())
    assert summary["images_failed"] == 1 and summary["failed"][0]["name"] == target

    metrics = json.loads((out / "metrics.json").read_text())
    per_image = json.loads((out / "per_image.json").read_text())
    for method in (NTDM, BASE):
        m = metrics[method]["L0"]
        assert m["n"] == 4 and m["n_failed"] == 1, method
        failed = next(s for s in per_image[method] if s["name"] == target)
        assert failed["failed"] and failed["pose_error"] == pytest.approx(math.pi) and failed["correct"] is False
        others = [s for s in per_image[method] if s["name"] != target]
        assert m["acc_pi6"] == sum(s["pose_error"] < math.pi / 6 for s in others) / 4  # the failure in the 4
        assert m["cls_acc"] == sum(s["correct"] for s in others) / 4
    ntdm_failed = next(s for s in per_image[NTDM] if s["name"] == target)
    assert ntdm_failed["amodal_iou"] == 0.0 and ntdm_failed["visible_iou"] == 0.0
    ious = [s["amodal_iou"] for s in per_image[NTDM]]
    assert metrics[NTDM]["L0"]["amodal_iou"] == pytest.approx(sum(ious) / 4)
    tables = (out / "tables.md").read_text()
    assert f"| {NTDM} |" in tables and "| 4 (1 failed) |" in tables

    monkeypatch.setattr(dataset_module.Pascal3DDataset, "__getitem__", original)
    assert main(args) == 0  # retried: a failed JSON does not mark the image done
    summary = json.loads((out / "infer" / "summary.json").read_text())
    assert summary["images_done"] == 1 and summary["images_skipped_existing"] == 3 and summary["images_failed"] == 0
    assert json.loads((out / "infer" / "L0" / f"{stem}.json").read_text())["status"] == "ok"
    assert json.loads((out / "metrics.json").read_text())[NTDM]["L0"]["n_failed"] == 0


def test_infer_with_a_corrupt_image_file_finishes_the_rest_exits_3_and_evaluate_counts_it(demo, tmp_path):
    """The issue's case through the CLI: a corrupt image file in the data set. ``ntdm infer``
    finishes the other images and exits 3; ``ntdm evaluate`` counts the image as wrong (pi,
    misclassified, IoU 0) and its table says 1 failed."""
    from ntdm.cli import main

    src, _ = demo
    data = tmp_path / "data"
    shutil.copytree(src / "data", data)
    bad = data / "test" / "images" / "car" / "car_test_00001.JPEG"
    assert bad.is_file()
    bad.write_bytes(bad.read_bytes()[:200])  # truncated
    infer = tmp_path / "infer"
    status = main(["infer", "--data", str(data), "--model", str(src / "train"), "--shapes", str(src / "shapes"),
                   "--out", str(infer), "--split", "test", "--backend", "raster", "--steps", "2", "--init-batch",
                   "144", "--search-maps", str(tmp_path / "maps"), "--no-mesh", "--quiet"])
    assert status == 3
    recs = {p.stem: json.loads(p.read_text()) for p in (infer / "L0").glob("*.json")}
    assert sorted(recs) == ["aeroplane_aeroplane_test_00000", "aeroplane_aeroplane_test_00001", "car_car_test_00000",
                           "car_car_test_00001"]
    assert recs["car_car_test_00001"]["status"] == "failed"
    assert "car_test_00001.JPEG" in recs["car_car_test_00001"]["error"]
    assert all(r["status"] == "ok" for k, r in recs.items() if k != "car_car_test_00001")

    assert main(["evaluate", f"NTDM={infer}", "--data", str(data), "--out", str(tmp_path / "eval"),
                 "--split", "test"]) == 0
    m = json.loads((tmp_path / "eval" / "metrics.json").read_text())["NTDM"]["L0"]
    per_image = {s["name"]: s for s in json.loads((tmp_path / "eval" / "per_image.json").read_text())["NTDM"]}
    assert m["n"] == 4 and m["n_failed"] == 1
    failed = per_image["car/car_test_00001"]
    assert (failed["pose_error"], failed["correct"], failed["amodal_iou"]) == (pytest.approx(math.pi), False, 0.0)
    assert m["acc_pi6"] == sum(s["pose_error"] < math.pi / 6 for s in per_image.values()) / 4
    assert m["amodal_iou"] == pytest.approx(sum(s["amodal_iou"] for s in per_image.values()) / 4)
    assert "| 4 (1 failed) |" in (tmp_path / "eval" / "tables.md").read_text()


def test_compare_row_groups_are_checked_on_the_command_line_and_in_the_settings(capsys):
    from ntdm.cli import build_parser
    from ntdm.demo import COMPARE_ROWS

    parse = build_parser().parse_args
    assert parse(["demo", "--compare"]).compare == COMPARE_ROWS
    assert parse(["demo", "--compare", "all"]).compare == COMPARE_ROWS
    assert parse(["demo", "--compare", "baselines,backend"]).compare == ("baselines", "backend")
    assert parse(["demo"]).compare is None
    with pytest.raises(SystemExit):
        parse(["demo", "--compare", "baselines,ablation"])
    assert "unknown row group(s) ['ablation']" in capsys.readouterr().err
    with pytest.raises(ValueError, match="compare"):
        DemoSettings(compare=("everything",))


def test_training_settings_reach_the_train_config():
    """The demo's training knobs (--train-seed, --train-occlusion[-min|-max]) end up in its
    TrainConfig; without them the training is the demo's seed with its occlusion augmentation
    (0.25, 10-40 %), and --train-occlusion 0 is the paper's unoccluded training."""
    from ntdm.cli import build_parser
    from ntdm.commands.demo import settings_from_args

    cfg = DemoSettings().train_config(seed=4)
    assert (cfg.seed, cfg.occlusion, cfg.occlusion_band) == (4, 0.25, (0.1, 0.4))
    assert DemoSettings(train_occlusion=0.0).train_config(seed=4).occlusion == 0.0
    with pytest.raises(ValueError, match="occlusion_band"):  # at once, before any stage runs
        DemoSettings(train_occlusion_min=0.5, train_occlusion_max=0.2)
    args = build_parser().parse_args(["demo", "--train-seed", "7", "--train-occlusion", "0.25",
                                      "--train-occlusion-min", "0.1", "--train-occlusion-max", "0.4"])
    cfg = settings_from_args(args).train_config(seed=4)
    assert (cfg.seed, cfg.occlusion, cfg.occlusion_band) == (7, 0.25, (0.1, 0.4))


def test_oracle_fits_classify_every_wrong_pose_by_the_losses_it_reports(demo, tmp_path):
    """scripts/oracle_fits.py on the finished demo: one row per validation image, the oracle fit
    starts at the true pose (so it ends near it after the few steps here), and every verdict is
    the one its own row's numbers give (a wrong pose is a search failure exactly when the oracle
    fit's loss, rescored under the same samples, is lower)."""
    oracle = load_script("oracle_fits")
    out, _ = demo
    assert oracle.main(["--demo", str(out), "--levels", "L0", "--noise-seeds", "3", "--json", str(tmp_path / "o.json")]) == 0
    res = json.loads((tmp_path / "o.json").read_text())
    assert res["noise_seeds"] == 3
    assert (tmp_path / "o.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # the chart beside it
    rows = res["rows"]
    assert len(rows) == TINY.val_per_level * len(TINY.categories)
    for r in rows:
        assert r["oracle_error_deg"] < 30.0  # two Adam steps from the true pose
        wrong = r["pipeline_error_deg"] >= 30.0
        expected = ("search" if r["oracle_loss"] < r["pipeline_loss"] else "model") if wrong else "right"
        assert r["verdict"] == expected
        assert r["margin"] == pytest.approx(r["pipeline_loss"] - r["oracle_loss"], abs=1e-12)
        # Monte-Carlo samples (spp 4 jittered): every rescoring seed gives another loss
        assert r["pipeline_loss_sd"] > 0 and r["oracle_loss_sd"] > 0 and r["margin_sd"] >= 0
    s = res["summary"]["L0"]
    assert s["n"] == len(rows) and s["right"] + s["search"] + s["model"] == s["n"]
    assert s["uncertain"] == sum(r["verdict"] != "right" and abs(r["margin"]) < 2 * r["margin_sd"] for r in rows)
    assert oracle.spread([1.0, 2.0, 3.0]) == pytest.approx(1.0)  # sample sd, n - 1
    assert oracle.uncertain({"verdict": "model", "margin": 0.001, "margin_sd": 0.0006})
    assert not oracle.uncertain({"verdict": "model", "margin": -0.0013, "margin_sd": 0.0006})
    assert not oracle.uncertain({"verdict": "right", "margin": 0.0, "margin_sd": 1.0})
    assert not oracle.uncertain({"verdict": "search", "margin": 0.0, "margin_sd": None})
    with pytest.raises(SystemExit):  # one extra seed has no spread
        oracle.main(["--demo", str(out), "--noise-seeds", "1"])
    assert oracle._verdict(math.radians(40), 0.5, 0.4) == "search"
    assert oracle._verdict(math.radians(40), 0.4, 0.4) == "model"
    assert oracle._verdict(math.radians(10), 0.4, 0.1) == "right"


def test_flip_margins_recomputes_the_choice_of_a_flip_start_run(demo, tmp_path):
    """scripts/flip_margins.py on an `ntdm infer --flip-start` run of the demo's model: at the
    run's own margin (0) every image's pose is the one the run reported (so the accuracy is the
    evaluation's), a margin too large for any flip to win switches no image, and the choice rule
    on hand-made starts is choose_start's."""
    from ntdm.cli import main as cli_main
    from ntdm.evaluation.run import load_results, score_results

    fm = load_script("flip_margins")
    out, _ = demo
    run = tmp_path / "flip"
    assert cli_main(["infer", "--data", str(out / "data"), "--model", str(out / "train"), "--shapes",
                     str(out / "shapes"), "--out", str(run), "--split", "test", "--subsets", "L0", "--steps", "2",
                     "--init-batch", "144", "--flip-start", "--flip-margin", "0", "--render-threads", "1",
                     "--quiet"]) == 0
    results = load_results(run)
    assert all(len(r["starts"][r["category"]]) == 2 for r in results)  # the pick and its flip
    res = fm.sweep(run, out / "data", "test", [0.0, 1e9])
    row = res["levels"]["L0"]
    right = sum(s.pose_error < math.pi / 6 for s in score_results(results, out / "data", "test"))
    assert row["n"] == len(results) and row["acc"][0] == right
    assert row["switched"][0] == sum(bool(next(o for o in r["starts"][r["category"]] if o["chosen"])["flip"])
                                     for r in results)
    assert row["switched"][1] == 0
    starts = [{"loss": 0.50, "flip": False, "result": [0, 0, 0, 5]}, {"loss": 0.495, "flip": True, "result": [3, 0, 0, 5]}]
    assert fm.choose(starts, 0.0) is starts[1] and fm.choose(starts, 0.01) is starts[0]
    two = {"starts": {"car": starts, "aeroplane": [{"loss": 0.497, "flip": False, "result": [1, 0, 0, 5]}]},
           "coverage_costs": {"car": 0.0, "aeroplane": 0.0}}
    assert fm.predicted(two, 0.0)[0] == "car" and fm.predicted(two, 0.01)[0] == "aeroplane"
    assert fm.main([str(run), "--data", str(out / "data"), "--split", "test", "--margins", "0,0.01",
                    "--json", str(tmp_path / "m.json")]) == 0
    assert json.loads((tmp_path / "m.json").read_text())["margins"] == [0.0, 0.01]
    with pytest.raises(SystemExit):
        fm.main([str(run), "--data", str(out / "data"), "--margins", "-1"])


def test_demo_variants_scores_a_variant_on_test_beside_the_demos_own_run(demo):
    """scripts/demo_variants.py --split test: the variant's run on the demo's test images, scored
    with the demo's own test run and the baseline it trained, all on the same images; the
    variant's settings are the demo's with the variant's change."""
    dv = load_script("demo_variants")
    out, _ = demo
    assert dv.main(["--demo", str(out), "--variants", "no-flip", "--split", "test", "--quiet"]) == 0
    metrics = json.loads((out / "variants_test" / "metrics.json").read_text())
    assert set(metrics) == {"NTDM (mitsuba, no-flip)", "NTDM (mitsuba)", "Res-Pose+Class (one network)"}
    for m in metrics.values():  # every method scored on the demo's test images
        assert m["L0"]["n"] == TINY.test_per_level * len(TINY.categories)
    runs = sorted((out / "infer_variants_test" / "no-flip" / "L0").glob("*.json"))
    assert len(runs) == TINY.test_per_level * len(TINY.categories)
    for j in runs:  # one start per category, as the variant asks
        r = json.loads(j.read_text())
        assert all(len(v) == 1 for v in r["starts"].values())


def test_amodal_area_counts_the_mask_pixels_of_each_image(demo, tmp_path, capsys):
    """scripts/amodal_area.py on the finished demo: each image's ratio is its predicted amodal
    PNG's pixel count over the annotation's amodal pixel count (counted here with PIL and numpy,
    not the package's readers), and each summary row is the median / shares of its images."""
    from PIL import Image

    area = load_script("amodal_area")
    out, _ = demo
    js = tmp_path / "a.json"
    assert area.main([str(out / "infer"), "--data", str(out / "data"), "--split", "test", "--json", str(js),
                      "--png", str(tmp_path / "a.png")]) == 0
    assert (tmp_path / "a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    res = json.loads(js.read_text())
    gt = _ground_truth(out / "data")
    assert len(res["images"]) == len(gt) == 4
    for im in res["images"]:
        rec = json.loads((out / "infer" / "L0" / (im["name"].replace("/", "_") + ".json")).read_text())
        pred = int((np.asarray(Image.open(out / "infer" / "L0" / rec["amodal_mask"])) > 0).sum())
        true = int(np.asarray(gt[im["name"]]["amodal_mask"]).astype(bool).sum())
        assert im["ratio"] == pytest.approx(pred / true, rel=1e-12)
        assert im["category"] == gt[im["name"]]["category"] and im["predicted"] == rec["category"]
    for row in res["rows"]:
        x = [i["ratio"] for i in res["images"] if i["category"] == row["category"] and
             (row["classified"] == "all" or (i["predicted"] == i["category"]) == (row["classified"] == "right"))]
        assert row["n"] == len(x) and row["median"] == pytest.approx(float(np.median(x)))
        assert row["above_2"] == pytest.approx(float(np.mean(np.array(x) > 2)))
    assert area.main([str(tmp_path / "nothing"), "--data", str(out / "data")]) == 2
    assert "no result JSONs" in capsys.readouterr().err

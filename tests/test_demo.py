"""A miniature end-to-end run of the demo pipeline (tiny data, few steps): every stage's output
exists, metrics.json has the documented layout, and a resumed run does no work again."""
import json

import pytest

from ntdm.evaluation.demo import DemoSettings, run_demo

TINY = DemoSettings(categories=("car",), per_category=2, levels=("L0",), val_per_level=1, test_per_level=1,
                    height=48, width=64,
                    focal=210.0, spp=1, cad_per_category=2, shape_steps=3, shape_level=2, train_epochs=1,
                    infer_steps=2, init_batch=144)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    return out, run_demo(out, seed=0, settings=TINY, progress=False)


def test_every_stage_writes_its_output(demo):
    out, res = demo
    assert (out / "data" / "manifest.json").exists()
    assert (out / "shapes" / "car" / "model.pt").exists()
    assert (out / "train" / "model.pt").exists()
    jsons = sorted((out / "infer" / "L0").glob("*.json"))
    assert len(jsons) == 1
    rec = json.loads(jsons[0].read_text())
    for key in ("amodal_mask", "visible_mask", "occlusion_mask", "overlay", "mesh"):
        assert (jsons[0].parent / rec[key]).exists(), key
    assert rec["category"] == "car" and len(rec["R"]) == 3


def test_metrics_json_layout(demo):
    out, _ = demo
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"NTDM (mitsuba)", "Res-Pose+Class (one network)"}  # the default backend and baseline
    per_split = metrics["NTDM (mitsuba)"]
    assert set(per_split) == {"L0"}
    base = metrics["Res-Pose+Class (one network)"]["L0"]
    assert base["n"] == 1 and base["cls_acc"] is not None and base["acc_pi6"] is not None
    m = per_split["L0"]
    assert {"acc_pi6", "acc_pi18", "median_deg", "amodal_iou", "cls_acc", "n"} <= set(m)
    assert m["n"] == 1 and m["cls_acc"] == 1.0  # one category: the class cannot be wrong
    assert 0.0 <= m["amodal_iou"] <= 1.0
    assert (out / "tables.md").read_text().startswith("# Results")


def test_masks_are_consistent(demo):
    from ntdm.export.files import read_mask_png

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
    assert summary["images_done"] == 0 and summary["images_skipped_existing"] == 1
    assert res["times_s"]["train"] < 5.0  # the trained model was reused


def test_compare_adds_every_table3_row_and_the_baselines(tmp_path):
    """``--compare``: the ablations, the other backend, the single-bin model and both feed-forward
    baselines end up in metrics.json and in the Table-3 Markdown."""
    from dataclasses import replace

    from ntdm.evaluation.demo import COMPARE_ROWS

    run_demo(tmp_path, seed=0, settings=replace(TINY, compare=COMPARE_ROWS), progress=False)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    expected = {"NTDM (raster)", "NTDM (mitsuba)", "w/o BG", "fix shape", "random latent init",
                "average latent init", "single bin (b = 1)", "Res-Pose", "Res-Class"}
    assert expected <= set(metrics), sorted(metrics)
    for name in expected:
        assert metrics[name]["L0"]["n"] == 1, name
    tables = (tmp_path / "tables.md").read_text()
    for name in ("w/o BG", "single bin (b = 1)", "Res-Pose"):
        assert name in tables


def test_compare_row_groups_are_checked_on_the_command_line_and_in_the_settings(capsys):
    from ntdm.cli import build_parser
    from ntdm.evaluation.demo import COMPARE_ROWS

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


def test_nuisance_subsets_become_table2_columns(tmp_path):
    from dataclasses import replace

    run_demo(tmp_path, seed=0, settings=replace(TINY, nuisances=("pose",), val_per_nuisance=1), progress=False)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    for per_split in metrics.values():  # NTDM and the baseline
        assert set(per_split) == {"L0", "pose"} and per_split["pose"]["n"] == 1
    assert "OOD nuisances (Table 2 layout)" in (tmp_path / "tables.md").read_text()

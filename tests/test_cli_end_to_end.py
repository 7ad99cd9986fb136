"""Every command through its entry point (``ntdm.cli.main``) on tiny inputs, and the resume rule
(ntdm.fingerprint) as a user meets it: a changed setting stops the command naming the setting and
``--overwrite``; ``--overwrite`` recomputes; the same settings resume without redoing work.

One module-scoped pipeline: make-data (2 categories, 2 training and 1 validation image each,
48x64 px, 1 spp) -> fit-shapes (3 steps, a level-1 template) -> train (1 epoch) -> infer (raster,
2 steps) -> evaluate. Tests that change a folder work on a copy of it.
"""
from __future__ import annotations

import contextlib
import io
import json
import math
import shutil
import statistics
from pathlib import Path

import numpy as np
import pytest
import torch

from ntdm.cli import main

CATS = ["aeroplane", "car"]
DATA = ["--categories", ",".join(CATS), "--per-category", "2", "--levels", "L0", "--val-per-level", "1",
        "--test-per-level", "1", "--nuisances", "", "--instances", "1", "--heldout-instances", "0", "--heldout-subtypes", "0", "--train-subtypes", "2",
        "--size", "48x64", "--focal", "210", "--spp", "1", "--workers", "1", "--quiet"]
FIT = ["--fast", "--steps", "3", "--level", "1", "--eval-samples", "200", "--n-points", "256", "--quiet"]
# One of the four 48x64 training images, a thin aeroplane, covers no texel centre of the 16x16
# texture (no visible texel: it trains nothing, ntdm.training.faults); the bound lets it be counted.
TRAIN = ["--fast", "--epochs", "1", "--batch-size", "2", "--texture-size", "16", "--n-positive", "50",
         "--n-negative", "50", "--n-class-negative", "20", "--feature-dim", "16", "--threads", "1", "--quiet",
         "--max-fault-fraction", "0.5"]
INFER = ["--backend", "raster", "--steps", "2", "--init-batch", "144", "--threads", "1", "--quiet"]
COMPARE = ["--poses", "1", "--mitsuba-fd-spp", "32", "--mitsuba-estimates", "1", "--shifts", "1", "--speed-reps", "1",
           "--quiet", "--settings", json.dumps({"height": 24, "width": 30, "focal": 112.5, "channels": 4,
                                                "texture_size": 16, "mitsuba_forward_spp": 16, "sigmas": [0.2, 1.0],
                                                "speed_channels": 8, "speed_texture_size": 32})]


def ntdm(*argv) -> tuple[int, str]:
    """``ntdm ARGV`` in this process: (exit status, stdout). The torch thread count is restored
    (some commands set their own)."""
    threads = torch.get_num_threads()
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            code = main([str(a) for a in argv])
    finally:
        torch.set_num_threads(threads)
    return code, out.getvalue()


def run_ok(*argv) -> str:
    code, out = ntdm(*argv)
    assert code == 0, f"ntdm {argv[0]} exited {code}"
    return out


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("cli")
    run_ok("make-data", d / "data", *DATA)
    run_ok("fit-shapes", d / "data" / "CAD", "--out", d / "shapes", *FIT)
    run_ok("train", "--data", d / "data", "--shapes", d / "shapes", "--out", d / "run", *TRAIN)
    run_ok("infer", "--data", d / "data", "--model", d / "run", "--shapes", d / "shapes", "--out", d / "infer",
           *INFER)
    run_ok("evaluate", f"NTDM={d / 'infer'}", "--data", d / "data", "--out", d / "results", "--split", "val")
    return d


def _val_items(d: Path) -> dict:
    from ntdm.data import Pascal3DDataset

    ds = Pascal3DDataset(d / "data", "val")
    return {ds[i]["name"]: ds[i] for i in range(len(ds))}


# ---- Each command ----

def test_make_data_writes_the_planned_images_with_matching_annotations(pipeline):
    from ntdm.data import Pascal3DDataset, load_cad_models
    from ntdm.data.silhouette import iou, silhouette

    manifest = json.loads((pipeline / "data" / "manifest.json").read_text())
    assert manifest["status"] == "complete"
    # 2 categories x (2 train + 1 val + 1 test) renders, one image each (L0 only)
    assert manifest["renders"] == 8 and manifest["images_written"] == 8
    assert manifest["counts"]["train"] == {"aeroplane": 2, "car": 2}
    cads = load_cad_models(pipeline / "data")
    assert sorted(cads) == CATS and all(len(m) == 2 for m in cads.values())
    for split, n in (("train", 4), ("val", 2), ("test", 2)):
        ds = Pascal3DDataset(pipeline / "data", split)
        assert len(ds) == n
        for i in range(n):
            it = ds[i]
            assert it["image"].shape == (3, 48, 64) and 0 <= float(it["image"].min()) < float(it["image"].max()) <= 1
            # the ground-truth mesh projected with the annotated camera covers the annotated mask
            mesh = cads[it["category"]][it["cad_index"] - 1]
            proj = silhouette(mesh.vertices, mesh.faces, it["camera"])
            assert iou(proj, it["amodal_mask"].numpy()) > 0.9, it["name"]
    assert {it[2] for it in Pascal3DDataset(pipeline / "data", "test").items} == {"aeroplane_test_00000",
                                                                                  "car_test_00000"}


def test_fit_shapes_fits_every_cad_model_of_every_category(pipeline):
    from ntdm.geometry import load_shape_models

    report = json.loads((pipeline / "shapes" / "report.json").read_text())
    assert sorted(report["categories"]) == CATS
    assert len(report["meshes"]) == 4
    for m in report["meshes"]:
        # 3 steps from an ellipsoid of the CAD models' mean half extents: coarse, but within a
        # tenth of the bounding-box diagonal (a wrong scale or axis order is several times more)
        assert 0 < m["chamfer_rel"] < 0.1, m
    models = load_shape_models(pipeline / "shapes")
    for c in CATS:
        model = models[c]
        assert model.template.shape == (42, 3)  # icosphere level 1
        for k, name in enumerate(("01", "02")):
            obj = (pipeline / "shapes" / c / "fitted" / f"{name}.obj").read_text().splitlines()
            verts = np.array([[float(x) for x in line.split()[1:4]] for line in obj if line.startswith("v ")])
            np.testing.assert_allclose(verts, model(model.one_hot(k + 1)).detach().numpy(), atol=1e-5)


def test_train_writes_a_loadable_model_a_per_step_log_and_metrics(pipeline):
    from ntdm.training import load_trained

    metrics = json.loads((pipeline / "run" / "metrics.json").read_text())
    log = [json.loads(x) for x in (pipeline / "run" / "log.jsonl").read_text().splitlines()]
    assert metrics["steps"] == len(log) == 2  # 4 training images, batches of 2, 1 epoch
    assert metrics["train_images"] == 4 and metrics["val_images"] == 2
    assert all(math.isfinite(e["loss"]) and e["lr"] == pytest.approx(3e-4) for e in log)
    assert metrics["final_loss"] == log[-1]["loss"]
    # the fallbacks: per step in the log, in total in metrics.json (the aeroplane without a visible texel)
    assert metrics["faults"] == {"occluder_failed": 0, "no_visible_texels": 1, "samples": 4, "fraction": 0.25}
    assert sum(e["faults"]["no_visible_texels"] for e in log) == 1
    assert 0 < metrics["chance_acc"] < 0.2 and 0 <= metrics["correspondence_acc"] <= 1
    tm = load_trained(pipeline / "run")
    assert tm.categories == CATS
    for t in tm.textures.values():
        assert t.shape[1:] == (16, 16, 16)
        assert torch.allclose(t.norm(dim=-1), torch.ones(()), atol=1e-4)  # unit features


def test_infer_writes_a_consistent_result_for_every_image(pipeline):
    from ntdm.camera import Camera
    from ntdm.export.results import read_result
    from ntdm.io import read_mask_png

    items = _val_items(pipeline)
    summary = json.loads((pipeline / "infer" / "summary.json").read_text())
    assert summary["images_done"] == 2 and summary["failed"] == [] and summary["backend"] == "raster"
    results = [read_result(p) for p in sorted((pipeline / "infer" / "L0").glob("*.json"))]
    assert sorted(r["name"] for r in results) == sorted(items)
    for r in results:
        assert r["category"] in CATS and r["steps"] == 2
        R = np.array(r["R"])
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-5)
        # R is the rotation of the reported angles (ntdm.camera's convention)
        cam = Camera.from_pose(r["azimuth"], r["elevation"], r["theta"], r["distance"], 48, 64, focal=r["focal"])
        np.testing.assert_allclose(cam.rotation().numpy(), R, atol=1e-5)
        amodal, visible = read_mask_png(r["amodal_mask"]), read_mask_png(r["visible_mask"])
        assert amodal.shape == (48, 64) and amodal.any() and not (visible & ~amodal).any()
        assert set(r["losses"]) <= set(CATS) and r["loss"] == pytest.approx(r["losses"][r["category"]])


@pytest.mark.parametrize("backend", ["raster", "mitsuba"])
def test_infer_in_worker_processes_gives_the_single_process_results(pipeline, tmp_path, backend):
    from ntdm.export.results import read_result

    args = ["infer", "--data", pipeline / "data", "--model", pipeline / "run", "--shapes", pipeline / "shapes",
            *INFER, "--backend", backend, "--render-threads", "1", "--no-mesh"]
    run_ok(*args, "--out", tmp_path / "one")
    # 2 images: the parent and a worker process, each taking the next image when free
    out = run_ok(*args, "--out", tmp_path / "two", "--workers", "2")
    assert json.loads(out.splitlines()[0])["images_done"] == 2
    summary = json.loads((tmp_path / "two" / "summary.json").read_text())
    assert summary["workers"] == 2 and summary["failed"] == []
    one, two = ({p.name: read_result(p) for p in (tmp_path / d / "L0").glob("*.json")} for d in ("one", "two"))
    assert sorted(one) == sorted(two) and len(one) == 2
    for name in one:  # bit for bit: each image is seeded by its index, on as many torch and Dr.Jit threads
        for key in ("category", "R", "T", "loss", "losses", "init_losses", "latent", "instance_scale", "steps_used"):
            assert one[name][key] == two[name][key], (name, key)
    # resumed with workers: nothing to do
    out = run_ok(*args, "--out", tmp_path / "two", "--workers", "2")
    assert json.loads(out.splitlines()[0])["images_skipped_existing"] == 2


@pytest.mark.parametrize("backend", ["raster", "mitsuba"])
def test_missing_search_maps_are_rendered_side_by_side_and_change_no_result(pipeline, tmp_path, monkeypatch, backend):
    """With two workers and no maps yet, the parent renders one category's maps while the worker
    process renders the other's, before either infers an image; the maps and the results are bit
    for bit those of one process."""
    import numpy as np

    from ntdm.export.results import read_result
    from ntdm.inference import workers

    started, commands = [], []
    real_start, real_send = workers._start, workers._Pool.send

    def spy_start(path, spec):
        started.append(path.name)
        return real_start(path, spec)

    def spy_send(pool, i, command):
        commands.append((i, command.get("maps")))
        return real_send(pool, i, command)

    monkeypatch.setattr(workers, "_start", spy_start)
    monkeypatch.setattr(workers._Pool, "send", spy_send)
    args = ["infer", "--data", pipeline / "data", "--model", pipeline / "run", "--shapes", pipeline / "shapes",
            *INFER, "--backend", backend, "--render-threads", "1", "--no-mesh"]
    run_ok(*args, "--out", tmp_path / "one", "--search-maps", tmp_path / "maps_one", "--workers", "1")
    run_ok(*args, "--out", tmp_path / "two", "--search-maps", tmp_path / "maps_two", "--workers", "2")
    assert started == ["worker0.pkl"]
    # the worker renders the second category's maps first, and is given images only after that
    assert commands[0] == (0, [CATS[1]]) and all(maps is None for _, maps in commands[1:])
    maps = {d: sorted((tmp_path / d).rglob("G.npy")) for d in ("maps_one", "maps_two")}
    assert len(maps["maps_one"]) == len(CATS) == len(maps["maps_two"])
    for a, b in zip(*maps.values()):
        assert a.relative_to(tmp_path / "maps_one") == b.relative_to(tmp_path / "maps_two")
        assert np.array_equal(np.load(a), np.load(b))
    one, two = ({p.name: read_result(p) for p in (tmp_path / d / "L0").glob("*.json")} for d in ("one", "two"))
    assert sorted(one) == sorted(two) and len(one) == 2
    for name in one:
        for key in ("category", "R", "T", "loss", "losses", "init_losses", "latent", "steps_used"):
            assert one[name][key] == two[name][key], (name, key)


def test_maps_that_cannot_be_prepared_are_left_to_the_images_own_inference(pipeline, tmp_path):
    """Preparing the maps is an optimisation: a category without a model prepares nothing (the
    image's inference raises the named error, which records the image as failed) instead of
    stopping the run."""
    from ntdm.inference.batch import ImageJob
    from ntdm.inference.config import cpu_config
    from ntdm.inference.models import load_models, renderers_for
    from ntdm.inference.pipeline import prepare_search_maps

    trained, shapes = load_models(pipeline / "run", pipeline / "shapes")
    job = ImageJob(pipeline / "data", tmp_path / "out", cpu_config(), "raster", "val", None, 0, False, tmp_path / "m")
    renderers = renderers_for(trained, job.cfg, "raster")
    assert job.prepare_maps(("L0", 0), trained, shapes, renderers, categories=["boat"]) == []
    data = job.dataset("L0")[0]
    with pytest.raises(ValueError, match=r"categories \['boat'\]: need both a shape model"):
        prepare_search_maps(data["image"], data["camera"], trained, shapes, renderers, job.cfg, ["boat"])
    assert not (tmp_path / "m").exists()
    assert sorted(job.prepare_maps(("L0", 0), trained, shapes, renderers, render=False)) == sorted(CATS)


def test_an_export_error_fails_only_its_image_and_the_run_exits_3(pipeline, tmp_path, monkeypatch):
    """A TypeError while writing one image's results (what .numpy() on a CUDA mask raised) marks
    that image failed, with the error and its type; the other image finishes; exit status 3."""
    import ntdm.export.results as results
    from ntdm.inference.batch import EXIT_IMAGES_FAILED

    victim = sorted(_val_items(pipeline))[0]
    real = results.write_png

    def write_png(path, image):  # inside write_result, whichever way the batch code imports it
        if Path(path).name.startswith(results.safe_name(victim) + "_"):
            raise TypeError("can't convert cuda:0 device type tensor to numpy")
        return real(path, image)

    monkeypatch.setattr(results, "write_png", write_png)
    out = tmp_path / "infer"
    code, _ = ntdm("infer", "--data", pipeline / "data", "--model", pipeline / "run", "--shapes", pipeline / "shapes",
                   "--out", out, *INFER)
    assert code == EXIT_IMAGES_FAILED == 3
    records = {r["name"]: r for r in map(results.read_result, sorted((out / "L0").glob("*.json")))}
    assert sorted(records) == sorted(_val_items(pipeline))
    assert records[victim]["status"] == "failed" and records[victim]["error_type"] == "TypeError"
    assert "cuda:0" in records[victim]["error"]
    assert all(r["status"] == "ok" for name, r in records.items() if name != victim)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["images_done"] == 1 and [f["name"] for f in summary["failed"]] == [victim]
def test_two_default_mitsuba_runs_give_the_same_poses_and_classes(pipeline, tmp_path):
    """``ntdm infer`` at its defaults (the Mitsuba backend, the CPU settings) twice on the same
    images, each in a fresh process whose Dr.Jit pool has every core (not the test worker's one
    thread): the same class, pose, shape and losses, bit for bit (one Dr.Jit thread by default,
    docs/decisions/201-reproducible-mitsuba.md)."""
    import os
    import subprocess
    import sys

    from ntdm.export.results import read_result

    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "PYTEST_XDIST_WORKER")}
    runs = {}
    for name in ("a", "b"):
        args = ["infer", "--data", pipeline / "data", "--model", pipeline / "run", "--shapes", pipeline / "shapes",
                "--out", tmp_path / name, "--no-mesh", "--quiet"]
        p = subprocess.run([sys.executable, "-m", "ntdm.cli", *map(str, args)], env=env, capture_output=True, text=True)
        assert p.returncode == 0, p.stderr
        runs[name] = {q.name: read_result(q) for q in (tmp_path / name / "L0").glob("*.json")}
    assert sorted(runs["a"]) == sorted(runs["b"]) and len(runs["a"]) == 2
    for image, a in runs["a"].items():
        b = runs["b"][image]
        assert a["backend"] == "mitsuba" and a["status"] == "ok"
        for key in ("category", "azimuth", "elevation", "theta", "distance", "R", "T", "latent", "instance_scale",
                    "loss", "losses", "steps_used", "starts"):
            assert a[key] == b[key], (image, key)


def test_a_worker_that_cannot_load_the_models_stops_the_run_naming_it(pipeline, tmp_path, monkeypatch):
    from ntdm.inference import workers
    from ntdm.inference.batch import infer_dataset
    from ntdm.inference.config import InferenceConfig
    from ntdm.inference.models import load_models

    trained, shapes = load_models(pipeline / "run", pipeline / "shapes")
    cfg = InferenceConfig(steps=2, init_batch=144)
    with pytest.raises(ValueError, match="model_dirs"):
        infer_dataset(pipeline / "data", tmp_path / "x", trained, shapes, cfg, backend="raster", workers=2)
    # the parent would infer both small images before the worker has loaded; its second image waits
    # for the worker's end, as a longer run's images would go on while it loads
    real_take, takes = workers._Pool.take, []

    def take(pool):
        if takes:
            with pool.cond:
                assert pool.cond.wait_for(lambda: pool.error, timeout=120)
        takes.append(1)
        return real_take(pool)

    monkeypatch.setattr(workers._Pool, "take", take)
    with pytest.raises(RuntimeError, match=r"inference worker 0 exited with status 1 .* rerun resumes"):
        infer_dataset(pipeline / "data", tmp_path / "out", trained, shapes, cfg, backend="raster", workers=2,
                      model_dirs=(tmp_path / "no-such-run", pipeline / "shapes"), progress=False, export_mesh=False)
    # the parent's image is kept: a rerun in one process resumes it
    summary = infer_dataset(pipeline / "data", tmp_path / "out", trained, shapes, cfg, backend="raster",
                            progress=False, export_mesh=False)
    assert summary["images_skipped_existing"] == 1 and summary["images_done"] == 1


def test_evaluate_scores_every_image_as_the_results_and_the_ground_truth_say(pipeline):
    from ntdm.camera import pose_rotation, rotation_error
    from ntdm.export.results import read_result
    from ntdm.io import read_mask_png

    items = _val_items(pipeline)
    results = [read_result(p) for p in sorted((pipeline / "infer" / "L0").glob("*.json"))]
    errors, correct, ious = [], [], []
    for r in results:
        gt = items[r["name"]]
        R_gt = pose_rotation(torch.tensor(gt["azimuth"]), torch.tensor(gt["elevation"]), torch.tensor(gt["theta"]))
        errors.append(float(rotation_error(torch.tensor(r["R"]), R_gt)))
        correct.append(r["category"] == gt["category"])
        a, b = read_mask_png(r["amodal_mask"]), gt["amodal_mask"].numpy()
        ious.append((a & b).sum() / (a | b).sum())
    m = json.loads((pipeline / "results" / "metrics.json").read_text())["NTDM"]["L0"]
    assert m["n"] == len(items) == 2
    assert m["acc_pi6"] == pytest.approx(np.mean([e < math.pi / 6 for e in errors]))
    assert m["acc_pi18"] == pytest.approx(np.mean([e < math.pi / 18 for e in errors]))
    assert m["median_deg"] == pytest.approx(math.degrees(statistics.median(errors)), rel=1e-4)
    assert m["cls_acc"] == pytest.approx(np.mean(correct))
    assert m["amodal_iou"] == pytest.approx(np.mean(ious), abs=1e-6)
    assert "| NTDM" in (pipeline / "results" / "tables.md").read_text()


def test_evaluate_counts_an_image_without_result_as_missing_and_wrong_unless_partial(pipeline, tmp_path):
    """One result JSON of the finished run deleted: the image still counts (the run's stage record
    names its subset), as a wrong prediction, "missing"; --allow-partial scores the other one alone
    and says "partial"."""
    infer = tmp_path / "infer"
    shutil.copytree(pipeline / "infer", infer)
    gone = sorted((infer / "L0").glob("*.json"))[0]
    gone.unlink()
    full = json.loads((pipeline / "results" / "metrics.json").read_text())["NTDM"]["L0"]
    out = run_ok("evaluate", f"NTDM={infer}", "--data", pipeline / "data", "--out", tmp_path / "full")
    m = json.loads((tmp_path / "full" / "metrics.json").read_text())["NTDM"]["L0"]
    assert (m["n"], m["n_failed"], m["n_missing"]) == (2, 0, 1)
    # the deleted image is scored as error pi, misclassified, IoU 0: no number can rise
    for key in ("acc_pi6", "acc_pi18", "cls_acc", "amodal_iou"):
        assert m[key] <= full[key] and m[key] <= 0.5, key
    assert "2 (1 missing)" in (tmp_path / "full" / "tables.md").read_text() and "1 missing" in out
    per_image = json.loads((tmp_path / "full" / "per_image.json").read_text())["NTDM"]
    assert sorted((r["missing"], r["failed"], r["pose_error"] == pytest.approx(math.pi)) for r in per_image)[-1] == \
        (True, True, True)
    coverage = json.loads((tmp_path / "full" / "settings.json").read_text())["coverage"]["NTDM"]
    assert coverage["source"] == "stage record" and coverage["subsets"] == ["L0"] and coverage["missing"] == {"L0": 1}

    out = run_ok("evaluate", f"NTDM={infer}", "--data", pipeline / "data", "--out", tmp_path / "part",
                 "--allow-partial")
    m = json.loads((tmp_path / "part" / "metrics.json").read_text())["NTDM"]["L0"]
    assert (m["n"], m["n_missing"], m["partial"]) == (1, 1, True)
    tables = (tmp_path / "part" / "tables.md").read_text()
    assert "1 (partial: 1 without result not scored)" in tables and "Partial: NTDM scored on the images" in tables
    assert "not scored: NTDM: 1" in out


def test_evaluate_refuses_a_run_of_another_split(pipeline, tmp_path, capsys):
    code, _ = ntdm("evaluate", f"NTDM={pipeline / 'infer'}", "--data", pipeline / "data", "--out", tmp_path / "x",
                   "--split", "test")
    assert code == 2
    assert "results of split 'val' (its stage record), evaluated against split 'test'" in capsys.readouterr().err


@pytest.fixture(scope="module")
def comparison(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("compare")
    run_ok("compare-backends", "--out", out, *COMPARE)
    return out


def test_compare_backends_reports_every_scene_with_agreeing_forwards_and_gradients(comparison):
    rep = json.loads((comparison / "comparison.json").read_text())
    assert rep["settings"]["height"] == 24 and rep["settings"]["sigmas"] == [0.2, 1.0]
    # 3 meshes x 1 pose x 2 textures
    assert sorted(s["name"] for s in rep["scenes"]) == sorted(f"{m}/{t}/pose0" for m in ("sphere", "deformed", "car")
                                                              for t in ("textured", "constant"))
    for s in rep["scenes"]:
        assert {"name", "mask_iou", "feat_l2", "grad"} <= set(s), s["name"]
        for backend in ("mitsuba", "raster"):
            assert {"rel_err", "cosine"} <= set(s["grad"][backend]), (s["name"], backend)
        assert s["mask_iou"] <= 1.0, s["name"]
        # At 24x30 the two masks differ only on the rim: a pixel-centre test against coverage > 0.5
        assert s["mask_disagree_off_rim"] == 0, s["name"]
        assert s["mask_iou"] > 0.6, s["name"]  # a one-pixel ring of a ~15x20 px silhouette
        # The unbiased references agree: the raster backend's hard forward, finite-differenced,
        # is within a few % of the Mitsuba FD (both estimate the same pixel-average derivative).
        assert s["grad_vs_mitsuba_fd"]["raster_hard_fd"]["rel_err"] < 0.1, s["name"]
        # Mitsuba's gradient estimates the derivative of its own forward: one estimate at 4 spp
        # against the 32-spp FD is noisy but right in direction and within a fifth.
        assert s["grad"]["mitsuba"]["cosine"] > 0.99 and s["grad"]["mitsuba"]["rel_err"] < 0.2, s["name"]
        g = np.array(s["vectors"]["mitsuba"])
        assert np.linalg.norm(g) > 0
    assert len(rep["sigma_sweep"]["rows"]) == 2 * 2  # sigmas x cull_backfaces
    spd = rep["speed"]
    assert spd["mitsuba_fwdbwd_ms"] > 0 and spd["raster_fwdbwd_ms"] > 0
    assert spd["ratio_raster_over_mitsuba"] == pytest.approx(spd["raster_fwdbwd_ms"] / spd["mitsuba_fwdbwd_ms"],
                                                             rel=1e-6)
    for name in ("comparison.md", "grad_errors.png", "sigma_sweep.png", "speed.png"):
        assert (comparison / name).stat().st_size > 0


def test_compare_backends_rerun_resumes_the_finished_scenes(comparison):
    """The same command again rewrites no scene file and reports the same scenes."""
    before = {p.name: p.stat().st_mtime_ns for p in (comparison / "scenes").iterdir()}
    scenes = json.loads((comparison / "comparison.json").read_text())["scenes"]
    run_ok("compare-backends", "--out", comparison, *COMPARE)
    assert {p.name: p.stat().st_mtime_ns for p in (comparison / "scenes").iterdir()} == before
    assert json.loads((comparison / "comparison.json").read_text())["scenes"] == scenes


def test_render_check_gradient_matches_its_finite_difference(tmp_path):
    from ntdm.io import read_mask_png

    out = run_ok("render-check", "--out", tmp_path)
    s = json.loads((tmp_path / "summary.json").read_text())
    d = s["dL_dscale"]
    # The README measures 1.3 % at seed 0 (one 16 + 8 spp estimate against a 256-spp FD); a
    # wrong silhouette term is off by ~100 % (README: no-silhouette column).
    assert d["rel_err"] < 0.05 and d["rel_err"] == pytest.approx(abs(d["grad"] - d["fd"]) / abs(d["fd"]))
    assert f"{100 * d['rel_err']:.2f} %" in out
    import cv2

    coverage = cv2.imread(str(tmp_path / "mask.png"), cv2.IMREAD_GRAYSCALE) / 255.0
    assert coverage.shape == (80, 100)
    assert coverage.sum() == pytest.approx(s["coverage_pixels"], abs=0.002 * coverage.size)  # 8-bit rounding
    grad = cv2.imread(str(tmp_path / "gradient.png"))
    assert grad.shape == (80, 100, 3) and grad[read_mask_png(tmp_path / "mask.png")].any()
    assert not grad[coverage == 0].any()  # gradients are drawn on the object only


# ---- The resume rule ----

def _numbers(x) -> list[float]:
    """Every number of a JSON value, depth first."""
    if isinstance(x, dict):
        return [v for k in sorted(x) for v in _numbers(x[k])]
    if isinstance(x, list):
        return [v for e in x for v in _numbers(e)]
    return [float(x)] if isinstance(x, (int, float)) and not isinstance(x, bool) else []


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_train_resumes_a_finished_run_without_work_and_stops_on_a_changed_setting(pipeline, tmp_path, capsys):
    run = _copy(pipeline / "run", tmp_path / "run")
    args = ["train", "--data", pipeline / "data", "--shapes", pipeline / "shapes", "--out", run]
    before = (run / "model.pt").stat().st_mtime_ns
    run_ok(*args, *TRAIN)
    assert (run / "model.pt").stat().st_mtime_ns == before  # the finished run was kept, not retrained

    changed = [*TRAIN, "--lr", "1e-3"]
    capsys.readouterr()
    assert ntdm(*args, *changed)[0] == 2
    err = capsys.readouterr().err
    assert f"{run}: holds train outputs" in err and "setting lr: 0.0003 -> 0.001" in err and "--overwrite" in err
    assert (run / "model.pt").stat().st_mtime_ns == before  # nothing was touched

    run_ok(*args, *changed, "--overwrite")
    log = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    assert len(log) == 2 and all(e["lr"] == pytest.approx(1e-3) for e in log)
    assert json.loads((run / ".ntdm-stage.json").read_text())["settings"]["lr"] == pytest.approx(1e-3)

    # Inference made with the old model is now stale: its input "model" changed.
    infer = _copy(pipeline / "infer", tmp_path / "infer")
    assert ntdm("infer", "--data", pipeline / "data", "--model", run, "--shapes", pipeline / "shapes",
                "--out", infer, *INFER)[0] == 2
    assert "input model: changed" in capsys.readouterr().err


def test_infer_resumes_finished_images_and_stops_on_a_changed_setting(pipeline, tmp_path, capsys):
    infer = _copy(pipeline / "infer", tmp_path / "infer")
    args = ["infer", "--data", pipeline / "data", "--model", pipeline / "run", "--shapes", pipeline / "shapes",
            "--out", infer]
    out = run_ok(*args, *INFER, "--no-mesh", "--limit", "1")  # which images and exports: not settings
    assert json.loads(out.splitlines()[0])["images_skipped_existing"] == 1

    changed = [*INFER, "--steps", "3"]
    capsys.readouterr()
    assert ntdm(*args, *changed)[0] == 2
    err = capsys.readouterr().err
    assert "setting config.steps: 2 -> 3" in err and "--overwrite" in err

    run_ok(*args, *changed, "--overwrite")
    summary = json.loads((infer / "summary.json").read_text())
    assert summary["images_done"] == 2 and summary["images_skipped_existing"] == 0
    assert all(json.loads(p.read_text())["steps"] == 3 for p in (infer / "L0").glob("*.json"))


def test_compare_backends_stops_on_a_changed_setting_and_overwrite_recomputes(comparison, tmp_path, capsys):
    out = _copy(comparison, tmp_path / "compare")
    assert ntdm("compare-backends", "--out", out, *COMPARE, "--speed-reps", "2")[0] == 2
    err = capsys.readouterr().err
    assert "setting settings.speed_reps: 1 -> 2" in err and "--overwrite" in err
    scene = out / "scenes" / "sphere_textured_pose0.json"
    before = scene.read_text()
    run_ok("compare-backends", "--out", out, *COMPARE, "--speed-reps", "2", "--overwrite")
    rep = json.loads((out / "comparison.json").read_text())
    assert rep["settings"]["speed_reps"] == 2 and rep["speed"]["setup"]["reps"] == 2
    # Recomputed, not reused: the scene file names the new stage. Its numbers are the same up to
    # the last bits of Mitsuba's atomic sums (the comparison is seeded).
    after, before = json.loads(scene.read_text()), json.loads(before)
    assert after["key"] != before["key"]
    assert _numbers(after["result"]) == pytest.approx(_numbers(before["result"]), rel=1e-5, abs=1e-9)


def test_make_data_grows_on_resume_and_stops_on_a_changed_setting(pipeline, tmp_path, capsys):
    data = _copy(pipeline / "data", tmp_path / "data")
    grown = [a if a != "2" or i != DATA.index("--per-category") + 1 else "3" for i, a in enumerate(DATA)]
    out = run_ok("make-data", data, *grown)
    assert json.loads(out)["renders"] == 2 and json.loads(out)["skipped"] == 8  # one more per category

    assert ntdm("make-data", data, *grown, "--spp", "2")[0] == 2
    err = capsys.readouterr().err
    assert "setting spp: 1 -> 2" in err and "--overwrite" in err
    assert ntdm("make-data", data, *DATA)[0] == 2  # fewer images than it holds: not a resume
    assert "setting per_category: 3 -> 2" in capsys.readouterr().err


def test_fit_shapes_stops_on_a_changed_setting_and_overwrite_refits(pipeline, tmp_path, capsys):
    shapes = _copy(pipeline / "shapes", tmp_path / "shapes")
    args = ["fit-shapes", pipeline / "data" / "CAD", "--out", shapes]
    assert ntdm(*args, *FIT, "--steps", "4")[0] == 2
    err = capsys.readouterr().err
    assert "setting config.steps: 3 -> 4" in err and "--overwrite" in err
    run_ok(*args, *FIT, "--steps", "4", "--overwrite")
    report = json.loads((shapes / "report.json").read_text())
    assert all(c["steps"] == 4 for c in report["categories"].values())


def test_a_code_change_stops_a_resumed_stage(pipeline, tmp_path, capsys, monkeypatch):
    import ntdm.fingerprint as fp

    run = _copy(pipeline / "run", tmp_path / "run")
    edited = {**fp.code_version(), "ntdm": "0" * 16}  # as if a line of ntdm/ had changed
    monkeypatch.setattr(fp, "code_version", lambda: edited)
    assert ntdm("train", "--data", pipeline / "data", "--shapes", pipeline / "shapes", "--out", run, *TRAIN)[0] == 2
    err = capsys.readouterr().err
    assert "code version: the ntdm source changed" in err and "-> 0000000000000000" in err

"""The offline benchmark generator (ntdm.data.generate, synth, occluders, ood): geometry and ground truth."""
import json
import math

import numpy as np
import pytest
import torch

from ntdm.camera import Camera
from ntdm.data import Pascal3DDataset, load_cad_models
from ntdm.data.cad import ROLE_HELDOUT_INSTANCE, ROLE_HELDOUT_SUBTYPE, ROLE_TRAIN
from ntdm.data.generate import NUISANCES, TRAIN_ELEVATION, TRAIN_THETA, Job, Settings, generate, plan
from ntdm.data.occluders import BANDS, occlude
from ntdm.data.ood import WEATHER, apply_weather
from ntdm.data.silhouette import iou, silhouette

SETTINGS = Settings(categories=("car", "aeroplane"), per_category=2, levels=("L0", "L1", "L2", "L3"), val_per_level=2,
                    nuisances=NUISANCES, val_per_nuisance=1, instances=1, heldout_instances=1, heldout_subtypes=1,
                    train_subtypes=2, height=96, width=128, focal=425.0, spp=4, seed=7)
N_NUISANCES = len(NUISANCES)


@pytest.fixture(scope="module")
def benchmark(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    manifest = generate(out, SETTINGS, workers=1, progress=False)
    return out, manifest


def test_sensor_projects_like_camera_project():
    """A small sphere at a known point lands where Camera.project puts its centre (off-centre principal, theta)."""
    from ntdm.data.synth import sensor_dict
    from ntdm.variant import mitsuba

    mi = mitsuba()
    cam = Camera.from_pose(0.8, 0.4, 0.3, 5.0, 96, 128, focal=425.0, principal=[57.0, 53.5])
    X = [0.25, -0.1, 0.2]
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "path", "max_depth": 2},
                          "sensor": sensor_dict(cam, spp=64),
                          "ball": {"type": "sphere", "center": X, "radius": 0.04},
                          "light": {"type": "point", "position": [0.0, -3.0, 3.0]}})
    alpha = np.array(mi.render(scene, seed=1))[..., 3]
    rows, cols = np.mgrid[0:96, 0:128] + 0.5
    centroid = np.array([(alpha * cols).sum(), (alpha * rows).sum()]) / alpha.sum()
    pix, depth = cam.project(torch.tensor([X]))
    expected = pix[0].numpy()
    # the projected centre of a sphere sits off its silhouette's centroid by ~ f r^2 x / z^3 < 0.02 px here
    np.testing.assert_allclose(centroid, expected, atol=0.1)
    assert alpha.sum() == pytest.approx(math.pi * (425.0 * 0.04 / float(depth[0])) ** 2, rel=0.05)


def test_projected_cad_mesh_reproduces_every_rendered_amodal_mask(benchmark):
    out, _ = benchmark
    cads = load_cad_models(out)
    subsets = ("L0", "L1", "L2", "L3") + SETTINGS.nuisances
    n = 0
    for split in ("train", "val"):
        for subset in subsets if split == "val" else ("L0",):
            ds = Pascal3DDataset(out, split, subset=subset)
            for i in range(len(ds)):
                it = ds[i]
                mesh = cads[it["category"]][it["cad_index"] - 1]
                proj = silhouette(mesh.vertices, mesh.faces, it["camera"])
                assert iou(proj, it["amodal_mask"].numpy()) >= 0.97, it["name"]
                n += 1
    assert n == 2 * (2 + 4 * 2 + N_NUISANCES)


def test_occlusion_ratios_fall_in_their_bands(benchmark):
    out, manifest = benchmark
    for level, (lo, hi) in BANDS.items():
        ds = Pascal3DDataset(out, "val", subset=level)
        assert len(ds) == 4
        for i in range(len(ds)):
            it = ds[i]
            amodal, occ = it["amodal_mask"].numpy(), it["occluder_mask"].numpy()
            assert lo <= (amodal & occ).sum() / amodal.sum() <= hi, it["name"]
        assert lo <= manifest["occlusion_ratio_range"][level][0] <= manifest["occlusion_ratio_range"][level][1] <= hi


def test_levels_share_the_clean_validation_renders(benchmark):
    out, _ = benchmark
    l0, l3 = Pascal3DDataset(out, "val", subset="L0"), Pascal3DDataset(out, "val", subset="L3")
    a, b = l0[0], l3[0]
    assert a["name"].split("/")[1] == b["name"].split("/")[1]
    assert torch.equal(a["amodal_mask"], b["amodal_mask"]) and a["azimuth"] == b["azimuth"]
    visible = ~b["occluder_mask"]
    diff = (a["image"] - b["image"]).abs().amax(0)
    assert float(diff[visible].mean()) < 0.02 < float(diff[b["occluder_mask"]].mean())  # only occluders changed pixels


def test_ood_subsets_leave_the_training_distribution(benchmark):
    out, _ = benchmark
    layout = SETTINGS.layout
    for cat in SETTINGS.categories:
        train_cads = set(layout.indices(cat, ROLE_TRAIN))
        for subset in ("L0", "L3", "pose", "texture"):
            val = Pascal3DDataset(out, "val", [cat], subset=subset)
            assert {val[i]["cad_index"] for i in range(len(val))} <= train_cads
        train = Pascal3DDataset(out, "train", [cat])
        assert {train[i]["cad_index"] for i in range(len(train))} <= train_cads
        shape = Pascal3DDataset(out, "val", [cat], subset="shape")
        assert {shape[i]["cad_index"] for i in range(len(shape))} <= set(layout.indices(cat, ROLE_HELDOUT_INSTANCE))
        subtype = Pascal3DDataset(out, "val", [cat], subset="subtype")
        assert {subtype[i]["cad_index"] for i in range(len(subtype))} <= set(layout.indices(cat, ROLE_HELDOUT_SUBTYPE))
    train = Pascal3DDataset(out, "train")
    for i in range(len(train)):
        assert math.radians(TRAIN_ELEVATION[0]) <= train[i]["elevation"] <= math.radians(TRAIN_ELEVATION[1])
        assert abs(train[i]["theta"]) <= math.radians(TRAIN_THETA) + 1e-6
    for cat in SETTINGS.categories:  # plans of many pose-nuisance jobs: all outside the training range
        for k in range(20):
            p = plan(SETTINGS, Job("val", cat, "pose", k))
            assert p.elevation > math.radians(TRAIN_ELEVATION[1]) or abs(p.theta) > math.radians(TRAIN_THETA)


def test_manifest_counts_and_resume_skips_finished_images(benchmark):
    out, manifest = benchmark
    counts = manifest["counts"]
    assert counts["train"] == {"car": 2, "aeroplane": 2}
    assert counts["val"]["carFGL3_BGL3"] == 2 and counts["val"]["aeroplane_weather"] == 1
    assert manifest["images_written"] == 2 * (2 + 4 * 2 + N_NUISANCES)
    assert manifest["renders"] == 2 * (2 + 2 + N_NUISANCES)
    ann = out / "val" / "annotations" / "car" / "car_00000.npz"
    before = ann.stat().st_mtime_ns
    again = generate(out, SETTINGS, workers=1, progress=False)
    assert again["renders"] == 0 and again["skipped"] == manifest["renders"]
    assert ann.stat().st_mtime_ns == before and again["counts"] == counts
    with pytest.raises(ValueError, match="spp: 4 -> 8"):
        generate(out, Settings(**{**SETTINGS.__dict__, "spp": 8}), workers=1, progress=False)
    assert json.loads((out / "manifest.json").read_text())["status"] == "complete"


def test_same_seed_gives_the_same_image(benchmark, tmp_path):
    out, _ = benchmark
    one = Settings(**{**SETTINGS.__dict__, "categories": ("car",), "per_category": 1, "levels": (), "nuisances": ()})
    generate(tmp_path, one, workers=1, progress=False)
    a = Pascal3DDataset(out, "train", ["car"])[0]
    b = Pascal3DDataset(tmp_path, "train", ["car"])[0]
    assert a["name"] == b["name"] and a["azimuth"] == b["azimuth"] and a["cad_index"] == b["cad_index"]
    assert torch.equal(a["amodal_mask"], b["amodal_mask"])
    assert float((a["image"] - b["image"]).abs().max()) <= 2.0 / 255  # the same path-traced image (JPEG-exact)


def test_occlude_reaches_each_band_on_a_disc():
    rows, cols = np.mgrid[0:96, 0:128]
    amodal = (rows - 48) ** 2 + (cols - 64) ** 2 < 35 ** 2
    image = np.full((96, 128, 3), 127, np.uint8)
    for level, (lo, hi) in BANDS.items():
        for seed in range(5):
            out, occ, ratio = occlude(image, amodal, (lo, hi), np.random.default_rng(seed))
            assert lo <= ratio <= hi and ratio == pytest.approx((occ & amodal).sum() / amodal.sum())
            assert np.array_equal(out[~occ], image[~occ])


@pytest.mark.parametrize("kind", WEATHER)
def test_weather_effects_change_the_image_deterministically(kind):
    img = np.random.default_rng(0).integers(0, 256, (64, 80, 3), dtype=np.uint8)
    a = apply_weather(img, kind, np.random.default_rng(1))
    b = apply_weather(img, kind, np.random.default_rng(1))
    assert a.shape == img.shape and a.dtype == np.uint8 and np.array_equal(a, b)
    assert np.abs(a.astype(int) - img).mean() > 10


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="categories"):
        Settings(categories=("spaceship",)).validate()
    with pytest.raises(ValueError, match="levels"):
        Settings(levels=("L4",)).validate()
    with pytest.raises(ValueError, match="heldout_subtypes: category 'car' has 9 subtype"):
        Settings(categories=("car",), heldout_subtypes=9).validate()
    with pytest.raises(ValueError, match="heldout_instances"):
        Settings(categories=("car",), nuisances=("shape",), heldout_instances=0).validate()


def test_procedural_cars_have_a_distinct_front_and_back():
    """On every car subtype the nose (-y, azimuth 0 looks at it) is lower than the tail, and the
    cabin sits behind the middle (the pickup's is forward: its load bed marks the tail): a
    front/back-symmetric car would make poses 180 degrees ambiguous."""
    from ntdm.data.cad import SUBTYPES, build_instance

    for sub in SUBTYPES["car"]:
        for i in range(3):
            mesh, _ = build_instance("car", sub.name, i, seed=0)
            v = mesh.vertices
            front, back = v[v[:, 1] < -0.45], v[v[:, 1] > 0.45]
            assert front[:, 2].max() < back[:, 2].max() - 0.02, (sub.name, i)
            top = v[v[:, 2] > v[:, 2].max() - 1e-6]  # the cabin roof
            if sub.name == "pickup":
                assert back[:, 2].max() > front[:, 2].max() + 0.05
            else:
                assert top[:, 1].mean() > 0.03, (sub.name, i)
            assert mesh.is_watertight


def test_test_split_is_held_out_and_leaves_val_unchanged(benchmark, tmp_path):
    """A test split is drawn like val from its own seeds: its own names and poses, the same
    layout, and adding it to a data set changes no existing image."""
    out, _ = benchmark
    grown = Settings(**{**SETTINGS.__dict__, "categories": ("car",), "per_category": 0, "levels": ("L0", "L2"),
                        "val_per_level": 1, "nuisances": ("pose",), "val_per_nuisance": 0, "test_per_level": 2,
                        "test_per_nuisance": 1})
    manifest = generate(tmp_path, grown, workers=1, progress=False)
    assert manifest["counts"]["test"] == {"car": 2, "carFGL2_BGL2": 2, "car_pose": 1}
    test = Pascal3DDataset(tmp_path, "test", ["car"], subset="L2")
    val = Pascal3DDataset(tmp_path, "val", ["car"], subset="L2")
    assert [test[k]["name"].split("/")[-1] for k in range(2)] == ["car_test_00000", "car_test_00001"]
    assert test[0]["azimuth"] != val[0]["azimuth"]
    assert len(Pascal3DDataset(tmp_path, "test", ["car"], subset="pose")) == 1
    # val's first image is the one the module's data set (no test split) holds
    ref = Pascal3DDataset(out, "val", ["car"], subset="L2")[0]
    assert val[0]["name"] == ref["name"] and val[0]["azimuth"] == ref["azimuth"]
    assert torch.equal(val[0]["amodal_mask"], ref["amodal_mask"])

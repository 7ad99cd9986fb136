"""The domain-shift image pipeline (ntdm.data.shift): ground truth, occlusion bands, determinism,
independence from the training pipeline, and the generator's shift split."""
from __future__ import annotations

import math
import sys

import numpy as np
import pytest
import torch
import trimesh

from ntdm.camera import Camera
from ntdm.data.cad import CadLayout, build_cad_model
from ntdm.data.occluders import BANDS
from ntdm.variant import mitsuba

LEVELS_ALL = ["L0", "L1", "L2", "L3"]
LAYOUT = CadLayout(instances=1, heldout_instances=0, heldout_subtypes=0, train_subtypes=2)
SPP = 4


def _camera(azimuth=0.7, elevation=0.25, theta=0.05, height=96, width=120) -> Camera:
    return Camera.from_pose(azimuth, elevation, theta, 5.0, height, width, focal=840.0 * height / 192)


@pytest.fixture(scope="module")
def car():
    return build_cad_model("car", 1, 0, LAYOUT)


@pytest.fixture(scope="module")
def aeroplane():
    return build_cad_model("aeroplane", 2, 0, LAYOUT)


@pytest.fixture(scope="module")
def car_levels(car):
    from ntdm.data.shift import render_levels

    return render_levels(car, _camera(), LEVELS_ALL, np.random.default_rng(5), 123, spp=SPP)


def _object_alone_mask(model, camera) -> np.ndarray:
    """The training pipeline's amodal mask of the object alone (synth.ray_cast_mask)."""
    from ntdm.data.synth import _mesh, ray_cast_mask

    mi = mitsuba()
    scene = {"type": "scene"}
    for i, (m, _) in enumerate(model.parts):
        scene[f"p{i}"] = _mesh(f"p{i}", [m], {"type": "diffuse"})
    return ray_cast_mask(mi.load_dict(scene), camera)


# ---- Ground truth ----

def test_the_same_inputs_give_identical_outputs(car, car_levels):
    from ntdm.data.shift import render_levels

    amodal, levels = render_levels(car, _camera(), LEVELS_ALL, np.random.default_rng(5), 123, spp=SPP)
    ref_amodal, ref = car_levels
    assert np.array_equal(amodal, ref_amodal)
    for lv in LEVELS_ALL:
        assert np.array_equal(levels[lv][0], ref[lv][0]), lv
        assert (levels[lv][1] is None) == (ref[lv][1] is None) and levels[lv][2] == ref[lv][2]
        if levels[lv][1] is not None:
            assert np.array_equal(levels[lv][1], ref[lv][1])


def test_a_level_does_not_depend_on_the_other_levels_asked_for(car, car_levels):
    from ntdm.data.shift import render_levels

    amodal, levels = render_levels(car, _camera(), ["L2"], np.random.default_rng(5), 123, spp=SPP)
    assert set(levels) == {"L2"} and np.array_equal(amodal, car_levels[0])
    assert np.array_equal(levels["L2"][0], car_levels[1]["L2"][0])
    assert np.array_equal(levels["L2"][1], car_levels[1]["L2"][1])


@pytest.mark.parametrize("pose", [(0.7, 0.25, 0.05), (3.9, -0.2, -0.1), (2.0, 0.7, 0.15)])
def test_amodal_mask_is_the_ray_cast_of_the_object_alone(car, pose):
    from ntdm.data.shift_placement import ObjectView

    cam = _camera(*pose)
    assert np.array_equal(ObjectView.of(car, cam).amodal, _object_alone_mask(car, cam))


def test_returned_amodal_mask_equals_synth_ray_cast(car, car_levels):
    assert np.array_equal(car_levels[0], _object_alone_mask(car, _camera()))
    assert car_levels[0].sum() > 500


def test_every_level_covers_a_fraction_inside_its_band(car_levels):
    amodal, levels = car_levels
    for lv, (lo, hi) in BANDS.items():
        image, occ, ratio = levels[lv]
        assert image.shape == (96, 120, 3) and image.dtype == np.uint8
        assert occ.shape == amodal.shape and occ.dtype == bool
        assert ratio == pytest.approx((amodal & occ).sum() / amodal.sum(), abs=1e-12)
        assert lo <= ratio <= hi, lv


def test_l0_has_no_occluder(car_levels):
    image, occ, ratio = car_levels[1]["L0"]
    assert occ is None and ratio == 0.0 and image.shape == (96, 120, 3)


def test_bands_are_reached_on_a_thin_object_from_several_views(aeroplane):
    from ntdm.data.shift_placement import ObjectView, place_with_retries

    for k, pose in enumerate([(0.3, 0.1, 0.0), (1.6, 0.5, 0.1), (4.4, -0.15, -0.05)]):
        view = ObjectView.of(aeroplane, _camera(*pose))
        for lv, (lo, hi) in BANDS.items():
            p = place_with_retries(view, lv, 40 + k, ("diffuse", None))
            assert lo + 0.1 * (hi - lo) <= p.coverage <= hi - 0.1 * (hi - lo), (pose, lv, p.kind)


def test_occluders_never_change_the_amodal_mask_and_hide_only_themselves(car):
    """The scenery never comes before the object; an occluder hides exactly the amodal pixels
    its mask says, and the object's visible pixels are the amodal mask minus those."""
    from ntdm.data.shift import LevelScene, draw_look
    from ntdm.data.shift_placement import ObjectView, place_with_retries

    for k, pose in enumerate([(0.7, 0.25, 0.05), (3.9, -0.2, -0.1), (5.5, 0.6, 0.0)]):
        cam = _camera(*pose)
        look = draw_look(car, cam, np.random.default_rng(k))
        view = ObjectView.of(car, cam)
        placements = [place_with_retries(view, lv, k, look.occluder_style) for lv in BANDS]
        scene = LevelScene(car, view, look, placements, SPP)
        labels = scene.labels()
        assert not (labels == 2).any() and np.array_equal(labels == 1, view.amodal)  # L0
        for lv in BANDS:
            scene.show(lv)
            labels = scene.labels()
            assert np.array_equal(view.amodal, ObjectView.of(car, cam).amodal)
            assert np.array_equal((labels == 1) | (view.amodal & (labels == 2)), view.amodal), (pose, lv)
            assert not ((labels == 1) & ~view.amodal).any()


def test_occluders_stay_clear_of_the_object_and_in_front_of_the_camera(car, aeroplane):
    from ntdm.data.shift_placement import NEAR, ObjectView, place_with_retries

    for model in (car, aeroplane):
        for k, pose in enumerate([(0.7, 0.25, 0.05), (2.5, -0.25, 0.0), (4.0, 0.75, -0.1)]):
            cam = _camera(*pose)
            view = ObjectView.of(model, cam)
            for lv in BANDS:
                for mesh, _, _ in place_with_retries(view, lv, 7 + k, ("diffuse", None)).parts:
                    pts = np.concatenate([mesh.vertices, trimesh.sample.sample_surface(mesh, 400, seed=k)[0]])
                    assert not model.mesh.contains(pts).any(), (model.category, pose, lv)
                    assert not mesh.contains(model.mesh.vertices).any(), (model.category, pose, lv)
                    depth = -(cam.to_view(torch.as_tensor(pts, dtype=torch.float32))[..., 2]).numpy()
                    assert depth.min() >= NEAR - 1e-5


def test_an_object_too_small_to_occlude_raises_a_clear_error(car):
    from ntdm.data.shift import render_levels

    tiny = Camera.from_pose(0.7, 0.25, 0.0, 5.0, 48, 60, focal=20.0)
    with pytest.raises(RuntimeError, match="too few to occlude"):
        render_levels(car, tiny, ["L0", "L1"], np.random.default_rng(0), 0, spp=1)
    amodal, levels = render_levels(car, tiny, ["L0"], np.random.default_rng(0), 0, spp=1)  # L0 needs no occluder
    assert levels["L0"][1] is None


def test_a_view_with_no_room_for_an_occluder_raises_after_every_retry(monkeypatch, car):
    """From 0.9 units away the car's box reaches the near side of the admissible depths: every
    draw misses, each from a fresh child generator, and the error names the level and band."""
    import ntdm.data.shift_placement as placement

    view = placement.ObjectView.of(car, Camera.from_pose(0.7, 0.25, 0.0, 0.9, 48, 60, focal=20.0))
    assert view.amodal.sum() > 100
    seeds = []
    original = placement.place_occluder

    def spy(view, band, rng, *args):
        seeds.append(tuple(rng.bit_generator.seed_seq.entropy))
        return original(view, band, rng, *args)

    monkeypatch.setattr(placement, "place_occluder", spy)
    with pytest.raises(RuntimeError, match=rf"no occluder reached the L2 band \(0.4, 0.6\) after {placement.ATTEMPTS} "
                                           r"draws .*reaches the camera"):
        placement.place_with_retries(view, "L2", 3, ("diffuse", None))
    assert len(set(seeds)) == len(seeds) == placement.ATTEMPTS


# ---- Independence from the training pipeline ----

# What the training pipeline draws its pixels from (ntdm.data.photos, occluders, silhouette,
# synth, training.occlusion): none of it may run while the shift pipeline renders.
TRAINING_FUNCTIONS = {
    "ntdm.data.photos": ("photo", "random_crop", "colour_jitter", "value_noise", "procedural_texture", "background"),
    "ntdm.data.occluders": ("shape_mask", "_patch", "occlude"),
    "ntdm.data.silhouette": ("planar_shadow",),
    "ntdm.data.synth": ("draw_look", "_role_bsdf", "scene_dict", "render_object", "composite", "synthesize",
                        "srgb_to_linear", "linear_to_srgb"),
    "ntdm.training.occlusion": ("training_patch",),
}
SHARED_KINDS = {"scene", "sensor", "film"}  # the sensor (perspective) and film (hdrfilm) are shared by design


def _spy(monkeypatch, calls: list[str]) -> None:
    """Record every call of TRAINING_FUNCTIONS, wherever a module imported them by name."""
    import importlib

    for module, names in TRAINING_FUNCTIONS.items():
        mod = importlib.import_module(module)
        for name in names:
            original = getattr(mod, name)

            def wrapper(*args, _original=original, _name=f"{module}.{name}", **kwargs):
                calls.append(_name)
                return _original(*args, **kwargs)

            for other in list(sys.modules.values()):
                if getattr(other, "__name__", "").startswith("ntdm") and getattr(other, name, None) is original:
                    monkeypatch.setattr(other, name, wrapper)


def _kind(mi, d: dict) -> str:
    """What a typed scene-description dict is, by loading it alone."""
    if d["type"] in ("scene", "rgb", "spectrum"):
        return {"scene": "scene"}.get(d["type"], "texture")
    obj = mi.load_dict(d)
    for kind, cls in (("integrator", mi.Integrator), ("sampler", mi.Sampler), ("rfilter", mi.ReconstructionFilter),
                      ("film", mi.Film), ("sensor", mi.Sensor), ("emitter", mi.Emitter), ("bsdf", mi.BSDF),
                      ("texture", mi.Texture), ("shape", mi.Shape)):
        if isinstance(obj, cls):
            return kind
    return "other"


def _plugin_types(monkeypatch, run) -> tuple[dict[str, set[str]], list[str]]:
    """{kind: plugin types} of every dict that ``run()`` passes to mi.load_dict (nested ones
    included), and the training functions it called."""
    mi = mitsuba()
    loaded, calls = [], []
    original = mi.load_dict

    def load_dict(d, *args, **kwargs):
        loaded.append(d)
        return original(d, *args, **kwargs)

    with monkeypatch.context() as m:
        m.setattr(mi, "load_dict", load_dict)
        _spy(m, calls)
        run()
    typed = []

    def walk(d):
        if isinstance(d, dict):
            if "type" in d:
                typed.append(d)
            for v in d.values():
                walk(v)

    for d in loaded:
        walk(d)
    kinds: dict[str, set[str]] = {}
    for d in typed:
        kinds.setdefault(_kind(mi, d), set()).add(d["type"])
    return kinds, calls


def test_the_shift_pipeline_shares_no_asset_with_the_training_pipeline(monkeypatch, car, aeroplane):
    """Both pipelines over the same CAD models and views: the plugin types of their integrators,
    samplers, filters, BSDFs, emitters, textures and shapes are disjoint (only the sensor and film
    are shared), and the shift pipeline calls none of the training pipeline's asset functions."""
    from ntdm.data.occluders import occlude
    from ntdm.data.photos import background
    from ntdm.data.shift import render_levels
    from ntdm.data.synth import draw_look, synthesize
    from ntdm.training.occlusion import training_patch

    views = [(car, _camera(0.7, 0.25, 0.05, 48, 60)), (aeroplane, _camera(2.2, 0.4, 0.0, 48, 60)),
             (car, _camera(4.1, -0.2, -0.1, 48, 60))]

    def training():
        for k, (model, cam) in enumerate(views):
            rng = np.random.default_rng(k)
            look = draw_look(rng, novel_materials=k == 1, view_dir=cam.center().numpy())
            image, amodal = synthesize(model, cam, background(48, 60, rng), look, rng, spp=1, seed=k)
            for patch in (None, training_patch):  # the benchmark's occluders, the training augmentation's
                try:
                    occlude(image, amodal, BANDS["L1"], rng, **({"patch": patch} if patch else {}))
                except RuntimeError:  # a band a thin object misses: the draws were made all the same
                    pass

    def shift():
        for k, (model, cam) in enumerate(views):
            render_levels(model, cam, LEVELS_ALL, np.random.default_rng(k), k, spp=1)

    train_kinds, train_calls = _plugin_types(monkeypatch, training)
    shift_kinds, shift_calls = _plugin_types(monkeypatch, shift)
    assert shift_calls == [], f"the shift pipeline used training assets: {sorted(set(shift_calls))}"
    assert {"ntdm.data.photos.photo", "ntdm.data.occluders.shape_mask"} <= set(train_calls)  # the spies work
    for kind in ("integrator", "sampler", "rfilter", "bsdf", "emitter", "texture"):
        assert train_kinds.get(kind) and shift_kinds.get(kind), kind
    for kind in set(train_kinds) | set(shift_kinds):
        if kind not in SHARED_KINDS:
            common = train_kinds.get(kind, set()) & shift_kinds.get(kind, set())
            assert not common, f"{kind}: both pipelines use {sorted(common)}"
    assert shift_kinds["sensor"] == train_kinds["sensor"] == {"perspective"}


def test_shift_assets_are_declared_disjoint_from_training_types():
    """The declared asset lists name none of the training pipeline's plugin types."""
    from ntdm.data import shift, shift_assets
    from ntdm.data.shift_textures import TEXTURE_TYPES

    training = {"path", "independent", "box", "principled", "envmap", "area", "rectangle", "bitmap", "rgb"}
    declared = {shift.INTEGRATOR["type"], *shift.SAMPLERS, *shift.FILTERS, *shift_assets.EMITTERS, *TEXTURE_TYPES}
    declared |= {b for kinds in shift_assets.BSDFS.values() for b in kinds}
    assert not declared & training


# ---- The generator's shift split ----

def test_generate_writes_a_shift_split_that_the_loader_reads(tmp_path):
    from ntdm.data import Pascal3DDataset, load_cad_models
    from ntdm.data.generate import Job, Settings, generate, plan
    from ntdm.data.silhouette import iou, silhouette

    settings = Settings(categories=("car",), per_category=0, val_per_level=0, nuisances=(), val_per_nuisance=0,
                        shift_per_level=1, instances=1, heldout_instances=0, heldout_subtypes=0, train_subtypes=1,
                        height=64, width=80, focal=280.0, spp=2, seed=3)
    manifest = generate(tmp_path, settings, workers=1, progress=False)
    assert manifest["counts"]["shift"] == {"car": 1, "carFGL1_BGL1": 1, "carFGL2_BGL2": 1, "carFGL3_BGL3": 1}
    p = plan(settings, Job("shift", "car", "val", 0))
    mesh = load_cad_models(tmp_path)["car"][p.cad_index - 1]
    items = {lv: Pascal3DDataset(tmp_path, split="shift", subset=lv)[0] for lv in LEVELS_ALL}
    for lv, it in items.items():
        assert it["image"].shape == (3, 64, 80) and it["name"].endswith("car_shift_00000")
        assert (it["azimuth"], it["elevation"], it["theta"]) == pytest.approx((p.azimuth, p.elevation, p.theta))
        assert it["distance"] == 5.0 and it["focal"] == 280.0 and it["cad_index"] == p.cad_index
        proj = silhouette(mesh.vertices, mesh.faces, it["camera"])
        assert iou(proj, it["amodal_mask"].numpy()) >= 0.97, lv
        assert torch.equal(it["amodal_mask"], items["L0"]["amodal_mask"])
    assert items["L0"]["occluder_mask"] is None
    it = items["L2"]
    amodal, occ = it["amodal_mask"].numpy(), it["occluder_mask"].numpy()
    assert BANDS["L2"][0] <= (amodal & occ).sum() / amodal.sum() <= BANDS["L2"][1]
    diff = (items["L0"]["image"] - it["image"]).abs().amax(0).numpy()
    assert diff[occ].mean() > diff[~occ].mean()  # the occluder is in the L2 image where its mask says
    assert math.isclose(manifest["occlusion_ratio_range"]["L2"][0], (amodal & occ).sum() / amodal.sum(), abs_tol=1e-4)

"""The pre-rendered initial search (ntdm.inference.search_maps) against the direct search.

For the raster backend the cached losses are the direct ones by algebra (``alpha max(f.F', c) =
max(f.alpha F', alpha c)``): equal to float rounding (measured 1e-7) in float32, 3e-6 in float16,
so the bound is 1e-4 relative. For Mitsuba with the same samples (one seed, no margin) the
``plain`` loss is linear in the pixel average, hence equal; ``max`` averages the per-sample max,
which is at least the max of the average: the cached loss can only be higher, and only at pixels
whose samples disagree on FG/BG (measured 5e-4 mean, 2e-3 max on this scene).
"""
import torch

from ntdm.camera import Camera
from ntdm.inference.config import InferenceConfig
from ntdm.inference.fit import FitProblem, Hypothesis, converged, initial_search, optimize_many, search_from_maps
from ntdm.inference.init_grid import initial_latents, pose_grid
from ntdm.inference.objective import Target, augment_texture
from ntdm.inference.pipeline import Renderers
from ntdm.inference.search_maps import SearchMapStore

import pytest

from _inference_fixtures import EllipsoidShapes, make_scene, smooth_texture

H, W, FOCAL = 32, 40, 180.0
GRID = dict(n_azimuth=12, n_elevation=2, n_theta=1)


@pytest.fixture(scope="module")
def shapes():
    return EllipsoidShapes("car", (0.5, 0.35, 0.3), torch.tensor([[0.2, 0.0, -0.2], [-0.1, 0.2, 0.2]]))


def _camera(shift=(0.0, 0.0)):
    return Camera.from_pose(1.0, 0.35, 0.15, 5.3, H, W, focal=FOCAL, principal=(W / 2 + shift[0], H / 2 + shift[1]))


def _target(renderer, shapes, tex):
    scene = make_scene(renderer, shapes, tex, _camera(), shapes.one_hot(2))
    return Target(scene.feature_map, scene.bank, "mean")


def _both(renderers, shapes, tex, target, cfg, camera, store=None):
    """(direct losses, cached losses) [P, k] of the same grid."""
    direct, _, _ = initial_search(renderers.get(H, W), shapes, augment_texture(tex), target, camera, cfg)
    store = store or renderers.search_store(cfg)
    maps = store.get("car", shapes, tex, camera, torch.stack(pose_grid(cfg), -1), initial_latents(shapes, "onehot"),
                     cfg.distance)
    cached, _, _ = search_from_maps(maps, target, camera, cfg)
    return direct, cached


@pytest.mark.parametrize("mode", ["max", "plain"])
@pytest.mark.parametrize("dtype", ["float32", "float16"])
def test_raster_cached_search_equals_direct(shapes, mode, dtype):
    rs = Renderers("raster")
    tex = smooth_texture(16)
    target = _target(rs.get(H, W), shapes, tex)
    cfg = InferenceConfig(**GRID, loss_mode=mode, search_dtype=dtype)
    direct, cached = _both(rs, shapes, tex, target, cfg, _camera())
    assert int(cached.argmin()) == int(direct.argmin())
    assert torch.allclose(cached, direct, rtol=1e-4, atol=0)


def test_integer_principal_shift_is_exact_and_fractional_is_close(shapes):
    rs = Renderers("raster")
    tex = smooth_texture(16)
    target = _target(rs.get(H, W), shapes, tex)
    cfg = InferenceConfig(**GRID, search_dtype="float32", search_margin=4)
    store = rs.search_store(cfg)
    _both(rs, shapes, tex, target, cfg, _camera(), store)  # maps for the centred principal point
    direct, cached = _both(rs, shapes, tex, target, cfg, _camera((2.0, -3.0)), store)
    assert torch.allclose(cached, direct, rtol=1e-4, atol=0)
    # Bilinear resampling of the maps blurs the rim by under a pixel: 0.4 % measured.
    direct, cached = _both(rs, shapes, tex, target, cfg, _camera((1.5, -0.75)), store)
    assert int(cached.argmin()) == int(direct.argmin())
    assert torch.allclose(cached, direct, rtol=1e-2, atol=0)
    assert store.rendered == 1  # every shift within the margin came from the first maps
    _both(rs, shapes, tex, target, cfg, _camera((4.5, 0.0)), store)
    assert store.rendered == 2  # past the margin: rendered anew for that principal point


@pytest.mark.parametrize("mode", ["max", "plain"])
def test_mitsuba_cached_search_matches_direct(shapes, mode):
    rs = Renderers("mitsuba", vary_seed=False, seed=3)  # the same samples in both paths
    tex = smooth_texture(16)
    target = _target(rs.get(H, W), shapes, tex)
    cfg = InferenceConfig(**GRID, loss_mode=mode, search_dtype="float32", search_margin=0)
    direct, cached = _both(rs, shapes, tex, target, cfg, _camera())
    assert int(cached.argmin()) == int(direct.argmin())
    if mode == "plain":
        assert torch.allclose(cached, direct, rtol=1e-4, atol=0)
    else:  # max of the pixel average <= average of the per-sample max
        assert bool((cached >= direct - 1e-5).all())
        assert float((cached - direct).max()) < 5e-3


def test_changed_texture_or_shape_renders_new_maps(shapes, tmp_path):
    rs = Renderers("raster")
    tex = smooth_texture(16)
    target = _target(rs.get(H, W), shapes, tex)
    cfg = InferenceConfig(**GRID)
    store = SearchMapStore(rs, tmp_path, cfg.search_margin, cfg.search_dtype, cfg.init_batch)
    _both(rs, shapes, tex, target, cfg, _camera(), store)
    _both(rs, shapes, tex, target, cfg, _camera(), store)
    assert store.rendered == 1
    other_tex = smooth_texture(16, seed=5)
    _, cached = _both(rs, shapes, other_tex, target, cfg, _camera(), store)
    assert store.rendered == 2
    tex.mul_(-1.0)  # an in-place change of the same tensor is a new texture too
    _both(rs, shapes, tex, target, cfg, _camera(), store)
    assert store.rendered == 3
    wider = EllipsoidShapes("car", (0.6, 0.35, 0.3), shapes.A.clone())
    _both(rs, wider, tex, target, cfg, _camera(), store)
    assert store.rendered == 4
    # A new store (a new process) finds every map set on disk and renders nothing.
    again = SearchMapStore(rs, tmp_path, cfg.search_margin, cfg.search_dtype, cfg.init_batch)
    direct, cached_disk = _both(rs, shapes, other_tex, target, cfg, _camera(), again)
    assert again.rendered == 0 and torch.equal(cached_disk, cached)


def test_a_damaged_map_folder_is_rendered_again(shapes, tmp_path):
    rs = Renderers("raster")
    tex = smooth_texture(16)
    target = _target(rs.get(H, W), shapes, tex)
    cfg = InferenceConfig(**GRID)
    _both(rs, shapes, tex, target, cfg, _camera(), SearchMapStore(rs, tmp_path, 4, "float16", 48))
    (g,) = tmp_path.glob("car-*/*/G.npy")
    g.write_bytes(g.read_bytes()[:100])  # truncated, as a killed copy would leave it
    store = SearchMapStore(rs, tmp_path, 4, "float16", 48)
    direct, cached = _both(rs, shapes, tex, target, cfg, _camera(), store)
    assert store.rendered == 1 and torch.allclose(cached, direct, rtol=1e-4, atol=0)


def test_batched_fits_equal_sequential_fits(shapes):
    rs = Renderers("raster")
    tex = smooth_texture(16)
    r = rs.get(H, W)
    target = _target(r, shapes, tex)
    tex_aug = augment_texture(tex)
    cfg = InferenceConfig(steps=12, converge_window=0)
    starts = [Hypothesis(torch.tensor(a), torch.tensor(0.2), torch.tensor(0.0), torch.tensor(5.0),
                         _camera().principal.clone(), shapes.one_hot(k), torch.ones(3))
              for a, k in ((0.8, 1), (1.3, 2), (2.5, 1))]
    problems = [FitProblem(r, shapes, tex_aug, target, FOCAL, s) for s in starts]
    together = optimize_many(problems, cfg)
    for p, joint in zip(problems, together):
        alone = optimize_many([p], cfg)[0]
        assert len(joint.losses) == len(alone.losses) == 12
        assert torch.allclose(torch.tensor(joint.losses), torch.tensor(alone.losses), rtol=0, atol=1e-4)
        # A batch sums in another order (1e-7 differences), which Adam's normalised steps carry
        # into the parameters: after 12 steps up to 1.1e-4 in the angles (1e-3 rad is 0.06
        # degrees) and 1.2e-3 in the latent, whose gradient is the smallest (measured).
        for name, tol in (("azimuth", 1e-3), ("elevation", 1e-3), ("theta", 1e-3), ("distance", 1e-3),
                          ("z", 5e-3), ("scale", 5e-3)):
            assert torch.allclose(getattr(joint.result, name), getattr(alone.result, name), atol=tol), name


def test_convergence_stop():
    flat = [0.5] * 20
    assert converged(flat, 10, 1e-3)
    assert not converged(flat[:19], 10, 1e-3)  # fewer than two windows: keep going
    falling = [0.5 - 0.001 * i for i in range(20)]  # 0.01 lower over one window
    assert not converged(falling, 10, 1e-3)
    assert converged(falling, 10, 0.02)
    assert not converged(flat, 0, 1.0)  # window 0 never stops


def test_a_fit_stops_at_convergence_and_records_its_steps(shapes):
    rs = Renderers("raster")
    tex = smooth_texture(16)
    r = rs.get(H, W)
    target = _target(r, shapes, tex)
    start = Hypothesis(torch.tensor(1.0), torch.tensor(0.35), torch.tensor(0.15), torch.tensor(5.3),
                       _camera().principal.clone(), shapes.one_hot(2), torch.ones(3))  # the true pose
    cfg = InferenceConfig(steps=200, converge_window=5, converge_tol=1e-3)
    (trace,) = optimize_many([FitProblem(r, shapes, augment_texture(tex), target, FOCAL, start)], cfg)
    assert 10 <= len(trace.losses) < 200
    assert converged(trace.losses, 5, 1e-3) and not converged(trace.losses[:-1], 5, 1e-3)

"""The pre-rendered initial search (ntdm.inference.search_maps) against the direct search.

For the raster backend the cached losses are the direct ones by algebra (``alpha max(f.F', c) =
max(f.alpha F', alpha c)``): equal to float rounding (measured 1e-7) in float32, 3e-6 in float16,
so the bound is 1e-4 relative. For Mitsuba with the same samples (one seed, no margin) the
``plain`` and ``fg-only`` losses are linear in the pixel average, hence equal; ``max`` averages the per-sample max,
which is at least the max of the average: the cached loss can only be higher, and only at pixels
whose samples disagree on FG/BG (measured 5e-4 mean, 2e-3 max on this scene).
"""
import pytest
import torch
from _inference_fixtures import EllipsoidShapes, make_scene, smooth_texture

from ntdm.camera import Camera
from ntdm.inference.config import InferenceConfig
from ntdm.inference.fit import initial_search, search_from_maps
from ntdm.inference.init_grid import initial_latents, pose_grid
from ntdm.inference.objective import Target, augment_texture
from ntdm.inference.pipeline import Renderers
from ntdm.inference.search_maps import SearchMapStore, maps_seed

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
    """(direct losses, cached losses) [P, k] of the same grid; a Mitsuba direct search draws the
    samples the maps were rendered with."""
    store = store or renderers.search_store(cfg)
    maps = store.get("car", shapes, tex, camera, torch.stack(pose_grid(cfg), -1), initial_latents(shapes, "onehot"),
                     cfg.distance)
    cached, _, _ = search_from_maps(maps, target, camera, cfg)
    renderers.reseed(maps_seed(maps.key))
    direct, _, _ = initial_search(renderers.get(H, W), shapes, augment_texture(tex), target, camera, cfg)
    return direct, cached


@pytest.mark.parametrize("mode", ["max", "plain", "fg-only"])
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


@pytest.mark.parametrize("mode", ["max", "plain", "fg-only"])
def test_mitsuba_cached_search_matches_direct(shapes, mode):
    rs = Renderers("mitsuba", vary_seed=False, seed=3)  # the same samples in both paths
    tex = smooth_texture(16)
    target = _target(rs.get(H, W), shapes, tex)
    cfg = InferenceConfig(**GRID, loss_mode=mode, search_dtype="float32", search_margin=0)
    direct, cached = _both(rs, shapes, tex, target, cfg, _camera())
    assert int(cached.argmin()) == int(direct.argmin())
    if mode in ("plain", "fg-only"):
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


def test_random_latents_come_from_a_pool_of_seeded_draws(shapes):
    """latent_init="random": each image's latents are one of ``random_pool`` fixed draws (which
    one, its generator decides), so at most that many map sets are ever rendered; with a pool of
    0 every image gets a fresh draw."""
    from ntdm.inference.init_grid import search_latents

    cfg = InferenceConfig(**GRID, latent_init="random", random_pool=3)
    draws = [search_latents(shapes, cfg, torch.Generator().manual_seed(s)) for s in range(24)]
    distinct = {tuple(d.flatten().tolist()) for d in draws}
    assert len(distinct) == 3  # 24 images, 3 draws (each picked with probability 1 - (2/3)^24 > 0.9999)
    for d in draws:  # random convex combinations of the subtype latents: rows on the simplex
        assert d.shape == (2, 2) and bool((d >= 0).all()) and torch.allclose(d.sum(-1), torch.ones(2))
    again = search_latents(shapes, cfg, torch.Generator().manual_seed(5))
    assert torch.equal(again, draws[5])  # the same image gets the same draw

    rs = Renderers("raster")
    tex = smooth_texture(16)
    store = rs.search_store(cfg)
    for d in draws[:8]:
        store.get("car", shapes, tex, _camera(), torch.stack(pose_grid(cfg), -1), d, cfg.distance)
    assert store.rendered == len({tuple(d.flatten().tolist()) for d in draws[:8]})

    fresh = InferenceConfig(**GRID, latent_init="random", random_pool=0)
    per_image = {tuple(search_latents(shapes, fresh, torch.Generator().manual_seed(s)).flatten().tolist())
                 for s in range(6)}
    assert len(per_image) == 6 and not per_image & distinct
    with pytest.raises(ValueError, match="random_pool"):
        InferenceConfig(latent_init="random", random_pool=-1)

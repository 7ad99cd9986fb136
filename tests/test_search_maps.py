"""The pre-rendered initial search (ntdm.inference.search_maps) against the direct search.

For the raster backend the cached losses are the direct ones by algebra (``alpha max(f.F', c) =
max(f.alpha F', alpha c)``): equal to float rounding (measured 1e-7) in float32, 3e-6 in float16,
so the bound is 1e-4 relative. For Mitsuba with the same samples (one seed, no margin) the
``plain`` and ``fg-only`` losses are linear in the pixel average, hence equal; ``max`` averages the per-sample max,
which is at least the max of the average: the cached loss can only be higher, and only at pixels
whose samples disagree on FG/BG (measured 5e-4 mean, 2e-3 max on this scene).
"""
from dataclasses import replace

import pytest
import torch
from _inference_fixtures import EllipsoidShapes, make_scene, smooth_texture

from ntdm.camera import Camera
from ntdm.inference.config import InferenceConfig
from ntdm.inference.init_grid import initial_latents, pose_grid
from ntdm.inference.map_store import SearchMapStore, maps_seed
from ntdm.inference.models import Renderers
from ntdm.inference.objective import Target, augment_texture
from ntdm.inference.search import initial_search, rerank_search, score_hypotheses, search_from_maps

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
    store = SearchMapStore(rs.backend, rs.settings, tmp_path, cfg.search_margin, cfg.search_dtype, cfg.init_batch)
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
    again = SearchMapStore(rs.backend, rs.settings, tmp_path, cfg.search_margin, cfg.search_dtype, cfg.init_batch)
    direct, cached_disk = _both(rs, shapes, other_tex, target, cfg, _camera(), again)
    assert again.rendered == 0 and torch.equal(cached_disk, cached)


def test_a_damaged_map_folder_is_rendered_again(shapes, tmp_path):
    rs = Renderers("raster")
    tex = smooth_texture(16)
    target = _target(rs.get(H, W), shapes, tex)
    cfg = InferenceConfig(**GRID)
    _both(rs, shapes, tex, target, cfg, _camera(), SearchMapStore(rs.backend, rs.settings, tmp_path, 4, "float16", 48))
    (g,) = tmp_path.glob("car-*/*/G.npy")
    g.write_bytes(g.read_bytes()[:100])  # truncated, as a killed copy would leave it
    store = SearchMapStore(rs.backend, rs.settings, tmp_path, 4, "float16", 48)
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


def test_common_samples_repeat_one_seed_and_leave_the_sequence_alone(shapes):
    """Inside ``common_samples`` every call draws the samples of the renderer's seed, and the
    calls after it draw what they would have drawn without it."""
    tex = smooth_texture(16)
    cam = _camera()
    verts = shapes(shapes.one_hot(2))

    def render(r):
        with torch.no_grad():
            return r.render(verts, shapes.faces, shapes.template, tex, cam).mask

    a, b = Renderers("mitsuba", seed=5).get(H, W), Renderers("mitsuba", seed=5).get(H, W)
    first, second = render(b), render(b)  # b: the plain sequence of seed 5
    assert not torch.equal(first, second)  # the sequence moves: the rim pixels' samples differ
    with a.common_samples():
        inside = [render(a) for _ in range(3)]
    assert all(torch.equal(x, first) for x in inside)  # every call: the samples of seed 5
    assert torch.equal(render(a), first)  # and the sequence did not move
    assert torch.equal(render(a), second)


@pytest.mark.parametrize("backend", ["mitsuba", "raster"])
def test_rerank_gives_the_direct_losses_and_choice(shapes, backend):
    """The cached search's re-rank (float16 maps on a margin, the renderers' own sampling)
    re-scores its best hypotheses exactly as the direct search scores them, whatever they are
    batched with, and so picks the direct search's best hypothesis."""
    rs = Renderers(backend)
    tex = smooth_texture(16)
    target = _target(rs.get(H, W), shapes, tex)
    cfg = InferenceConfig(**GRID, search_rerank=6, init_batch=5)
    cam = _camera((1.0, -2.0))
    poses, latents = torch.stack(pose_grid(cfg), -1), initial_latents(shapes, "onehot")
    maps = rs.search_store(cfg).get("car", shapes, tex, cam, poses, latents, cfg.distance)
    renderer, aug = rs.get(H, W), augment_texture(tex)
    cached = search_from_maps(maps, target, cam, cfg)
    direct, _, _ = initial_search(renderer, shapes, aug, target, cam, cfg)
    reranked, _, _ = rerank_search(renderer, shapes, aug, target, cam, cfg, cached)
    top = torch.topk(cached[0].reshape(-1), 6, largest=False).indices
    assert torch.allclose(reranked.reshape(-1)[top], direct.reshape(-1)[top], rtol=1e-6, atol=0)
    rest = torch.ones(direct.numel(), dtype=torch.bool)
    rest[top] = False
    assert torch.equal(reranked.reshape(-1)[rest], cached[0].reshape(-1)[rest])  # the others keep the maps' losses
    assert int(reranked.argmin()) == int(direct.argmin())
    # the same hypotheses alone, in another order and batch size: the same losses
    again = score_hypotheses(renderer, shapes, aug, target, cam, replace(cfg, init_batch=2), poses, latents,
                             top.flip(0))
    assert torch.allclose(again.flip(0), direct.reshape(-1)[top], rtol=1e-6, atol=0)


def test_rerank_zero_is_the_maps_alone(shapes):
    rs = Renderers("raster")
    tex = smooth_texture(16)
    target = _target(rs.get(H, W), shapes, tex)
    cfg = InferenceConfig(**GRID, search_rerank=0)
    maps = rs.search_store(cfg).get("car", shapes, tex, _camera(), torch.stack(pose_grid(cfg), -1),
                                    initial_latents(shapes, "onehot"), cfg.distance)
    cached = search_from_maps(maps, target, _camera(), cfg)
    assert rerank_search(rs.get(H, W), shapes, augment_texture(tex), target, _camera(), cfg, cached) is cached

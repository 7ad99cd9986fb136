"""The covered-background cost m of the "max" rule: a covered pixel that the background explains
better scores ``c - m`` instead of ``c`` (ntdm.inference.objective), the same in every backend,
in the search from maps and in the objective."""
import pytest
import torch
import torch.nn.functional as F
from _backends import available_backends
from _inference_fixtures import EllipsoidShapes, make_scene, smooth_texture

from ntdm.camera import Camera
from ntdm.inference.config import InferenceConfig, cpu_config
from ntdm.inference.init_grid import initial_latents, pose_grid
from ntdm.inference.models import Renderers
from ntdm.inference.objective import Objective, Target, augment_texture, pixel_rule
from ntdm.inference.search import initial_search, search_from_maps
from ntdm.renderer import compose_similarity, make_renderer
from ntdm.template import icosphere

H, W, C = 24, 30, 5
MITSUBA = [b for b in available_backends() if b != "raster"]


def _scene(feature_map=None, background=None):
    t, f = icosphere(2)
    verts = t * torch.tensor([0.5, 0.4, 0.35])
    g = torch.Generator().manual_seed(3)
    tex = F.normalize(torch.randn(7, 8, 8, C, generator=g), dim=-1)
    fmap = F.normalize(torch.randn(C, H, W, generator=g), dim=0) if feature_map is None else feature_map
    beta = F.normalize(torch.randn(C, generator=g), dim=0) if background is None else background
    return verts, f, t, tex, fmap, beta


def _camera(distance=5.0) -> Camera:
    return Camera.from_pose(0.5, 0.3, 0.1, distance, H, W, focal=0.9 * W / (2 * 0.6 / 5.0),
                            principal=[W / 2 + 0.7, H / 2 - 0.4])


def _losing_background(tex):
    """Image features e everywhere, beta = e and the texture made orthogonal to e: c = 1 and
    f.F' = 0 on every covered sample, so the background wins each by 1 (more than any margin < 1)."""
    e = F.normalize(torch.randn(C, generator=torch.Generator().manual_seed(5)), dim=0)
    tex = F.normalize(tex - (tex @ e)[..., None] * e, dim=-1)
    return e[:, None, None].expand(C, H, W).contiguous(), e, tex


@pytest.mark.parametrize("margin", [0.0, 0.25])
@pytest.mark.parametrize("soft", [True, False])
def test_raster_similarity_is_the_composition_with_the_margin(margin, soft):
    """``alpha max(x, c - m) + (1 - alpha) c = max(alpha x + (1 - alpha) c, c - alpha m)``."""
    verts, faces, uv, tex, fmap, beta = _scene()
    r = make_renderer("raster", H, W, soft=soft)
    d = torch.tensor(5.0, requires_grad=True)
    own = r.similarity(verts, faces, uv, tex, _camera(d), fmap, beta, margin=margin)
    g_own, = torch.autograd.grad(own.loss, d)
    comp = compose_similarity(r.render(verts, faces, uv, tex, _camera(d), beta), fmap, beta, "max", margin)
    g_comp, = torch.autograd.grad(comp.loss, d)
    assert torch.allclose(own.score, comp.score, atol=1e-6) and torch.allclose(g_own, g_comp, rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize("backend", available_backends())
def test_a_covered_pixel_the_background_wins_costs_the_margin(backend):
    """Where the background beats the texture on every covered sample, score = c - m alpha exactly:
    the loss grows by m * mean(alpha) over the margin-free one, and its gradient by m d mean(alpha)."""
    verts, faces, uv, tex, _, _ = _scene()
    fmap, beta, tex = _losing_background(tex)
    settings = {"spp": 4, "vary_seed": False} if backend != "raster" else {}
    r = make_renderer(backend, H, W, **settings)
    m = 0.3
    d0 = torch.tensor(5.0, requires_grad=True)
    free = r.similarity(verts, faces, uv, tex, _camera(d0), fmap, beta)
    g_free, = torch.autograd.grad(free.loss, d0)
    d1 = torch.tensor(5.0, requires_grad=True)
    charged = r.similarity(verts, faces, uv, tex, _camera(d1), fmap, beta, margin=m)
    g_charged, = torch.autograd.grad(charged.loss, d1)
    assert float((tex.reshape(-1, C) @ beta).abs().max()) < 1e-6
    assert torch.allclose(free.score, torch.ones(H, W), atol=1e-6)  # c = 1 everywhere, covering is free
    assert torch.allclose(charged.score, 1.0 - m * charged.mask, atol=1e-5)
    assert float(charged.loss - free.loss) == pytest.approx(m * float(charged.mask.mean()), abs=1e-5)
    assert float(g_free) == pytest.approx(0.0, abs=1e-6)
    # Farther away, less coverage: the charged loss falls with distance.
    assert float(g_charged) < 0 and not bool(charged.foreground.any())


@pytest.mark.parametrize("backend", MITSUBA)
def test_mitsuba_margin_changes_nothing_where_the_object_always_wins(backend):
    """With f.beta far below every f.F' the max never picks the background: margin or not, the same
    score and gradient (same samples)."""
    verts, faces, uv, tex, _, _ = _scene()
    e = F.normalize(torch.randn(C, generator=torch.Generator().manual_seed(7)), dim=0)
    fmap, beta = e[:, None, None].expand(C, H, W).contiguous(), -3.0 * e
    r = make_renderer(backend, H, W, spp=4, vary_seed=False)
    outs = []
    for m in (0.0, 0.5):
        d = torch.tensor(5.0, requires_grad=True)
        out = r.similarity(verts, faces, uv, tex, _camera(d), fmap, beta, margin=m)
        outs.append((out.score.detach(), torch.autograd.grad(out.loss, d)[0]))
    assert torch.allclose(outs[0][0], outs[1][0], atol=1e-6) and torch.allclose(outs[0][1], outs[1][1], atol=1e-6)


def test_cached_search_equals_direct_with_the_margin():
    """The maps' composite ``max(f.G, A (c - m)) + (1 - A) c`` is the raster's per pixel."""
    shapes = EllipsoidShapes("car", (0.5, 0.35, 0.3), torch.tensor([[0.2, 0.0, -0.2], [-0.1, 0.2, 0.2]]))
    rs = Renderers("raster")
    tex = smooth_texture(16)
    h, w = 32, 40
    cam = Camera.from_pose(1.0, 0.35, 0.15, 5.3, h, w, focal=180.0, principal=(w / 2, h / 2))
    scene = make_scene(rs.get(h, w), shapes, tex, cam, shapes.one_hot(2))
    target = Target(scene.feature_map, scene.bank, "mean")
    cfg = InferenceConfig(n_azimuth=12, n_elevation=2, n_theta=1, covered_bg_cost=0.2)
    maps = rs.search_store(cfg).get("car", shapes, tex, cam, torch.stack(pose_grid(cfg), -1),
                                    initial_latents(shapes, "onehot"), cfg.distance)
    cached, _, _ = search_from_maps(maps, target, cam, cfg)
    direct, _, _ = initial_search(rs.get(h, w), shapes, augment_texture(tex), target, cam, cfg)
    free, _, _ = initial_search(rs.get(h, w), shapes, augment_texture(tex), target, cam,
                                InferenceConfig(n_azimuth=12, n_elevation=2, n_theta=1))
    assert torch.allclose(cached, direct, rtol=1e-4, atol=0)
    assert bool((direct >= free - 1e-6).all()) and float((direct - free).max()) > 1e-3  # it charges


def test_the_margin_belongs_to_the_max_rule_only():
    assert pixel_rule("max", 0.1).margin == 0.1 and pixel_rule("max").margin == 0.0
    with pytest.raises(ValueError, match="covered_bg_cost: only the 'max' loss mode"):
        pixel_rule("plain", 0.1)
    with pytest.raises(ValueError, match="covered_bg_cost: only the 'max' loss mode"):
        InferenceConfig(loss_mode="fg-only", covered_bg_cost=0.1)
    with pytest.raises(ValueError, match="covered_bg_cost: expected a finite number >= 0"):
        InferenceConfig(covered_bg_cost=-0.1)
    with pytest.raises(ValueError, match="margin: expected a finite number >= 0"):
        verts, faces, uv, tex, fmap, beta = _scene()
        make_renderer("raster", H, W).similarity(verts, faces, uv, tex, _camera(), fmap, beta, margin=float("nan"))
    target = Target(*_scene()[4:5], torch.randn(3, C), "mean")
    assert Objective.from_config(target, InferenceConfig(covered_bg_cost=0.2)).rule.margin == 0.2


def test_infer_drops_the_default_cost_under_another_loss_mode_and_keeps_an_asked_one():
    """``ntdm infer --loss-mode fg-only`` runs (the CPU default's cost belongs to the 'max' rule);
    asking for a cost beside it is the contradiction the config names."""
    from ntdm.cli import build_parser
    from ntdm.commands.infer import config_from_args

    parse = build_parser().parse_args
    base = ["infer", "--data", "D", "--model", "M", "--shapes", "S", "--out", "O"]
    assert config_from_args(parse(base)).covered_bg_cost == cpu_config().covered_bg_cost == 0.3
    cfg = config_from_args(parse(base + ["--loss-mode", "fg-only"]))
    assert cfg.loss_mode == "fg-only" and cfg.covered_bg_cost == 0.0
    assert config_from_args(parse(base + ["--paper"])).covered_bg_cost == 0.0
    with pytest.raises(ValueError, match="covered_bg_cost: only the 'max' loss mode"):
        config_from_args(parse(base + ["--loss-mode", "plain", "--covered-bg-cost", "0.1"]))

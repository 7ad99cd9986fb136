"""Cross-backend agreement at 80 x 100: the raster forward against the Mitsuba forward."""
import importlib

import pytest
import torch
import torch.nn.functional as F
from _raster_threads import one_thread  # noqa: F401  (autouse fixture)

from ntdm.camera import Camera
from ntdm.renderer import make_renderer
from ntdm.template import icosphere

try:
    importlib.import_module("ntdm.mi_integrator.renderer")
except Exception as exc:  # noqa: BLE001 - no usable Mitsuba here (e.g. libLLVM missing)
    pytest.skip(f"Mitsuba backend unavailable: {exc}", allow_module_level=True)

H, W = 80, 100


@pytest.fixture(scope="module")
def scene():
    t, f = icosphere(4)
    bump = 1.0 + 0.2 * torch.exp(-((t - torch.tensor([0.5, -0.7, 0.4])) ** 2).sum(-1) / 0.2)
    v = t * bump[:, None] * torch.tensor([0.45, 0.35, 0.3])
    cam = Camera.from_pose(0.3, 0.2, 0.1, 5.0, H, W, focal=3000.0 / 8)
    torch.manual_seed(0)
    # Smooth texture: the box filter (Mitsuba's pixel average) and the pixel-centre sample agree.
    tex = F.interpolate(torch.randn(7, 8, 6, 6), size=(64, 64), mode="bicubic", align_corners=False)
    tex = F.normalize(tex.permute(0, 2, 3, 1), dim=-1).contiguous()
    mitsuba = make_renderer("mitsuba", H, W, spp=64, sppp=0, vary_seed=False)
    return dict(v=v, f=f, t=t, cam=cam, tex=tex, mitsuba=mitsuba, bg=torch.zeros(8))


def _iou(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a & b).sum()) / float((a | b).sum())


def _interior(mask: torch.Tensor) -> torch.Tensor:
    """Pixels at least 2 px inside the mask (both backends' rim treatment differs by design)."""
    return F.max_pool2d((mask < 0.99).float()[None, None], 5, 1, 2)[0, 0] == 0


def test_hard_raster_mask_matches_mitsuba(scene):
    args = (scene["v"], scene["f"], scene["t"], scene["tex"], scene["cam"], scene["bg"])
    m = scene["mitsuba"].render(*args)
    r = make_renderer("raster", H, W, soft=False, supersample=4).render(*args)
    assert _iou(m.mask > 0.5, r.mask > 0.5) >= 0.98
    # Both are box-filtered coverages: per-pixel agreement up to sampling noise on the rim.
    assert float((m.mask - r.mask).abs().sum()) < 0.1 * float((m.mask > 0).sum() - (m.mask > 0.99).sum()) + 1


def test_soft_raster_mask_matches_mitsuba_up_to_its_rim_dilation(scene):
    # SoftRas's union over the front and the back face of each rim edge counts the rim twice,
    # which dilates the 0.5-level of the soft mask by ~0.4 px at sigma = 0.2 (documented bias).
    args = (scene["v"], scene["f"], scene["t"], scene["tex"], scene["cam"], scene["bg"])
    m = scene["mitsuba"].render(*args)
    r = make_renderer("raster", H, W).render(*args)
    assert _iou(m.mask > 0.5, r.mask > 0.5) >= 0.95
    assert bool(((m.mask > 0.5) & ~(r.mask > 0.5)).sum() <= 5)  # dilation only: it does not lose pixels


def test_gbuffers_agree(scene):
    m = scene["mitsuba"].gbuffer(scene["v"], scene["f"], scene["t"], scene["cam"])
    r = make_renderer("raster", H, W).gbuffer(scene["v"], scene["f"], scene["t"], scene["cam"])
    assert float((m.face == r.face).float().mean()) > 0.995
    same = (m.face == r.face) & r.hit
    assert torch.allclose(m.depth[same], r.depth[same], atol=1e-4)
    assert torch.allclose(m.normal[same], r.normal[same], atol=1e-3)
    assert torch.allclose(m.uv[same], r.uv[same], atol=1e-3)


def test_single_bin_features_agree_inside_the_mask(scene):
    # Texture addressing alone (one bin, no view dependence).
    tex = scene["tex"][:1]
    args = (scene["v"], scene["f"], scene["t"], tex, scene["cam"], scene["bg"])
    m = scene["mitsuba"].render(*args)
    r = make_renderer("raster", H, W, soft=False).render(*args)
    inner = _interior(m.mask)
    err = (m.features - r.features).norm(dim=0)[inner]
    assert float(err.mean()) < 0.02 * float(r.features.norm(dim=0)[inner].mean())


def test_seven_bin_features_agree_inside_the_mask(scene):
    args = (scene["v"], scene["f"], scene["t"], scene["tex"], scene["cam"], scene["bg"])
    m = scene["mitsuba"].render(*args)
    r = make_renderer("raster", H, W, soft=False).render(*args)
    inner = _interior(m.mask)
    err = (m.features - r.features).norm(dim=0)[inner]
    assert float(err.mean()) < 0.02 * float(r.features.norm(dim=0)[inner].mean())

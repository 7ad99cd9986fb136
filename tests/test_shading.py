"""The shading model (ntdm.shading) and its Dr.Jit mirror (ntdm.mi_integrator.shading_dr).

The torch functions against known answers and the reference gather; every Dr.Jit function
against its torch twin on random inputs, values and gradients (Dr.Jit in float32 against torch in
float64: the tolerances are float32 rounding of O(10) operations); and a tensor temperature,
which both backends must differentiate (against central differences of their own forwards with
fixed samples, where the forward is smooth in T).
"""
import importlib
import math

import pytest
import torch
import torch.nn.functional as F

from ntdm.camera import Camera
from ntdm.renderer import make_renderer
from ntdm.shading import (
    POLAR_AXIS,
    bilinear_taps,
    bin_rotations,
    polar_uv,
    sample_texture,
    shade,
    shade_reference,
    surface_uv,
    texel_terms,
    view_coefficients,
)
from ntdm.template import icosphere

try:
    sdr = importlib.import_module("ntdm.mi_integrator.shading_dr")
    from ntdm.mi_integrator.shading_dr import dr, mi
except Exception as exc:  # noqa: BLE001 - no usable Mitsuba here (e.g. libLLVM missing)
    sdr, NO_DRJIT = None, f"Mitsuba backend unavailable: {exc}"
else:
    NO_DRJIT = ""
needs_drjit = pytest.mark.skipif(sdr is None, reason=NO_DRJIT)


# ---- The torch reference ----

def test_bins_are_sixty_degrees_from_the_identity():
    R = bin_rotations(7)
    assert torch.allclose(R[0], torch.eye(3))
    for r in R[1:]:
        angle = math.acos((float(torch.trace(r)) - 1) / 2)
        assert abs(angle - math.pi / 3) < 1e-5
        assert torch.allclose(r @ r.T, torch.eye(3), atol=1e-6)


def test_coefficients_sum_to_one_and_favour_the_identity_facing_the_camera():
    n = torch.tensor([[0.0, -1.0, 0.0]])
    d = torch.tensor([[0.0, -1.0, 0.0]])
    alpha = view_coefficients(n, d, bin_rotations(7), temperature=5.0)
    assert abs(float(alpha.sum()) - 1) < 1e-6
    assert int(alpha.argmax()) == 0
    assert torch.allclose(view_coefficients(n, d, bin_rotations(1)), torch.ones(1, 1))


def test_a_tensor_temperature_is_the_float_one_and_gets_its_derivative():
    g = torch.Generator().manual_seed(4)
    n = F.normalize(torch.randn(50, 3, generator=g, dtype=torch.float64), dim=-1)
    d = F.normalize(torch.randn(50, 3, generator=g, dtype=torch.float64), dim=-1)
    R = bin_rotations(7).double()
    T = torch.tensor(3.0, dtype=torch.float64, requires_grad=True)
    alpha = view_coefficients(n, d, R, T)
    assert torch.equal(alpha.detach(), view_coefficients(n, d, R, 3.0))
    # d alpha_b / dT = alpha_b (l_b - sum_k alpha_k l_k) with l_b = dot(d, R_b n).
    logits = torch.einsum("bij,nj,ni->nb", R, n, d)
    expected = alpha * (logits - (alpha * logits).sum(-1, keepdim=True))
    w = torch.randn(50, 7, generator=g, dtype=torch.float64)
    (grad,) = torch.autograd.grad((alpha * w).sum(), T)
    assert torch.allclose(grad, (expected * w).sum().detach(), rtol=1e-12, atol=1e-12)


def test_texel_centres_are_exact_and_u_wraps():
    tex = torch.randn(2, 8, 8, 3)
    q = 8
    uv = torch.tensor([[(3 + 0.5) / q, (5 + 0.5) / q], [0.0, 0.5 / q], [1.0, 0.5 / q]])
    out = sample_texture(tex, uv)
    assert torch.allclose(out[0], tex[:, 5, 3], atol=1e-6)
    seam = 0.5 * (tex[:, 0, 0] + tex[:, 0, q - 1])  # u = 0 lies halfway between the last and first texel
    assert torch.allclose(out[1], seam, atol=1e-6) and torch.allclose(out[2], seam, atol=1e-6)


def test_shade_with_one_bin_is_the_plain_texture():
    tex = torch.randn(1, 4, 4, 5)
    uv = torch.rand(10, 2)
    n = F.normalize(torch.randn(10, 3), dim=-1)
    assert torch.allclose(shade_reference(tex, uv, n, -n), sample_texture(tex, uv)[:, 0])


def test_gathered_shading_equals_the_texture_reference():
    torch.manual_seed(2)
    tex = torch.randn(7, 16, 16, 5, requires_grad=True)
    uv = torch.rand(200, 2)
    uv[:10, 0] = torch.tensor([0.0, 1.0, 0.999, 0.001, 0.5, 0.03, 0.97, 0.25, 0.75, 0.5])  # seam
    uv[:10, 1] = torch.tensor([0.0, 1.0, 0.01, 0.99, 0.5, 0.0, 1.0, 0.02, 0.98, 0.3])  # poles
    uv.requires_grad_(True)
    n = F.normalize(torch.randn(200, 3), dim=-1).requires_grad_(True)
    d = F.normalize(torch.randn(200, 3), dim=-1)
    w = torch.randn(200, 5)
    ref = shade_reference(tex, uv, n, d, 5.0)
    got = shade(tex, uv, n, d, 5.0)
    assert torch.allclose(got, ref, atol=1e-5)
    g_ref = torch.autograd.grad((ref * w).sum(), (tex, uv, n))
    g_got = torch.autograd.grad((got * w).sum(), (tex, uv, n))
    for a, b in zip(g_got, g_ref):
        assert torch.allclose(a, b, atol=1e-4)
    assert torch.allclose(sample_texture(tex, uv)[:, 0], shade(tex[:1], uv, n, d, 5.0), atol=1e-5)


def test_polar_uv_on_the_axis_has_its_value_and_a_zero_gradient():
    p = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, -2.0], [1e-5, -1e-5, 0.5], [0.3, -0.4, 0.2]], requires_grad=True)
    uv = polar_uv(p)
    assert torch.equal(uv.detach(), polar_uv(p.detach()))
    assert torch.allclose(uv[:2, 1].detach(), torch.tensor([0.0, 1.0]))
    (g,) = torch.autograd.grad(uv.sum(), p)
    assert bool(torch.isfinite(g).all()) and torch.equal(g[:3], torch.zeros(3, 3))
    assert float(g[3].abs().sum()) > 0.1  # off the axis the gradient is there


# ---- The Dr.Jit mirror against its torch twin ----

N = 256


def _unit(g: torch.Generator, n: int = N) -> torch.Tensor:
    return F.normalize(torch.randn(n, 3, generator=g, dtype=torch.float64), dim=-1)


def _floats(t: torch.Tensor, grad: bool = False):
    x = mi.Float(t.float().contiguous().reshape(-1))
    if grad:
        dr.enable_grad(x)
    return x


def _vec3(t: torch.Tensor, grad: bool = False):
    xs = [_floats(t[:, k], grad) for k in range(3)]
    return mi.Vector3f(*xs), xs


def _back(x) -> torch.Tensor:
    return x.torch().double()


def _weighted(values: list, w: torch.Tensor):
    """``sum_k w[:, k] values[k]`` per lane: the Dr.Jit side of ``(out * w).sum()``."""
    total = values[0] * _floats(w[:, 0])
    for k in range(1, len(values)):
        total = total + values[k] * _floats(w[:, k])
    return total


def _grads(xs) -> torch.Tensor:
    return torch.stack([_back(dr.grad(x)) for x in xs], -1)


def _camera_frame_bins(g: torch.Generator) -> torch.Tensor:
    """Bin rotations as the Mitsuba backend passes them: ``R R_b R^T`` for a random rotation R."""
    q, _ = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=torch.float64))
    return q @ bin_rotations(7).double() @ q.T


@needs_drjit
def test_view_coefficients_mirror():
    g = torch.Generator().manual_seed(0)
    n, d, R = _unit(g), _unit(g), _camera_frame_bins(g)
    w = torch.randn(N, 7, generator=g, dtype=torch.float64)
    n_t, R_t, T_t = n.clone().requires_grad_(), R.clone().requires_grad_(), torch.tensor(3.7, dtype=torch.float64,
                                                                                        requires_grad=True)
    ref = view_coefficients(n_t, d, R_t, T_t)
    g_n, g_R, g_T = torch.autograd.grad((ref * w).sum(), (n_t, R_t, T_t))

    n_dr, n_parts = _vec3(n, grad=True)
    R_dr, T_dr = _floats(R, grad=True), _floats(torch.tensor([3.7]), grad=True)
    alpha = sdr.view_coefficients(n_dr, _vec3(d)[0], R_dr, T_dr)
    assert len(alpha) == 7
    got = torch.stack([_back(a) for a in alpha], -1)
    assert torch.allclose(got, ref.detach(), atol=2e-6)
    dr.backward_from(_weighted(alpha, w))
    assert torch.allclose(_grads(n_parts), g_n, rtol=1e-4, atol=1e-5)
    assert torch.allclose(_back(dr.grad(R_dr)).reshape(7, 3, 3), g_R, rtol=1e-4, atol=1e-4)
    assert torch.allclose(_back(dr.grad(T_dr))[0], g_T, rtol=1e-4)


@needs_drjit
def test_polar_uv_and_surface_uv_mirror():
    g = torch.Generator().manual_seed(1)
    p = torch.randn(N, 3, generator=g, dtype=torch.float64) * 0.7
    p[:3] = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, -0.5], [1e-6, 2e-6, 0.8]], dtype=torch.float64)  # on the axis
    assert bool((p[:3, :2].square().sum(-1) <= POLAR_AXIS * p[:3].square().sum(-1)).all())
    w = torch.randn(N, 2, generator=g, dtype=torch.float64)
    p_t = p.clone().requires_grad_()
    ref = polar_uv(p_t)
    (g_ref,) = torch.autograd.grad((ref * w).sum(), p_t)

    p_dr, parts = _vec3(p, grad=True)
    uv = sdr.polar_uv(p_dr)
    got = torch.stack([_back(uv.x), _back(uv.y)], -1)
    assert torch.allclose(got, ref.detach(), atol=2e-6)
    dr.backward_from(uv.x * _floats(w[:, 0]) + uv.y * _floats(w[:, 1]))
    g_got = _grads(parts)
    assert bool(torch.isfinite(g_got).all()) and torch.equal(g_got[:3], torch.zeros(3, 3, dtype=torch.float64))
    # |d uv / dp| ~ 1 / (2 pi rho): relative float32 rounding of O(10) operations.
    assert torch.allclose(g_got, g_ref, rtol=1e-4, atol=1e-5)

    three = sdr.surface_uv([_floats(p[:, k]) for k in range(3)])
    assert torch.equal(torch.stack([_back(three.x), _back(three.y)], -1), got)
    given = torch.rand(N, 2, generator=g, dtype=torch.float64)
    two = sdr.surface_uv([_floats(given[:, 0]), _floats(given[:, 1])])
    assert torch.allclose(torch.stack([_back(two.x), _back(two.y)], -1), surface_uv(given), atol=1e-7)


def _uv_with_edges(g: torch.Generator, q: int) -> torch.Tensor:
    uv = torch.rand(N, 2, generator=g, dtype=torch.float64)
    uv[:8] = torch.tensor([[0.0, 0.0], [1.0, 1.0], [0.5 / q, 0.5 / q], [1 - 0.25 / q, 0.1 / q],
                           [0.25 / q, 1 - 0.1 / q], [3.5 / q, 5.5 / q], [0.999, 0.5], [0.001, 0.5]])
    return uv


@needs_drjit
def test_bilinear_taps_mirror():
    q = 16
    g = torch.Generator().manual_seed(2)
    uv = _uv_with_edges(g, q)
    r = torch.randn(N, 4, generator=g, dtype=torch.float64)
    uv_t = uv.float().requires_grad_()
    idx, w = bilinear_taps(uv_t, q)
    (g_ref,) = torch.autograd.grad((w * r.float()).sum(), uv_t)

    parts = [_floats(uv[:, k], grad=True) for k in range(2)]
    idx_dr, w_dr = sdr.bilinear_taps(mi.Point2f(*parts), q)
    assert torch.equal(torch.stack([x.torch().long() for x in idx_dr], -1), idx)
    assert torch.allclose(torch.stack([_back(x) for x in w_dr], -1), w.double(), atol=1e-6)
    dr.backward_from(_weighted(w_dr, r))
    # dw/du is +-q times a weight: float32 products of values <= q. Where v sits exactly on the
    # clamp's end (a texel centre of the border row) the derivative is a one-sided choice, which
    # the two clamps make differently: those rows are left out.
    g_got = torch.stack([_back(dr.grad(x)) for x in parts], -1)
    y = uv[:, 1].float() * q - 0.5
    smooth = (y != 0) & (y != q - 1)
    assert int((~smooth).sum()) == 1
    assert torch.allclose(g_got[smooth], g_ref.double()[smooth], atol=1e-4)


@needs_drjit
def test_texel_terms_mirror():
    q = 8
    g = torch.Generator().manual_seed(3)
    uv, n, d, R = _uv_with_edges(g, q), _unit(g), _unit(g), _camera_frame_bins(g)
    c = torch.randn(N, 28, generator=g, dtype=torch.float64)
    n_t, T_t = n.clone().requires_grad_(), torch.tensor(5.0, dtype=torch.float64, requires_grad=True)
    taps, coeffs = texel_terms(uv, n_t, d, R, T_t, q)
    assert taps.shape == coeffs.shape == (N, 28)
    g_n, g_T = torch.autograd.grad((coeffs * c).sum(), (n_t, T_t))

    n_dr, n_parts = _vec3(n, grad=True)
    T_dr = _floats(torch.tensor([5.0]), grad=True)
    uv_dr = mi.Point2f(_floats(uv[:, 0]), _floats(uv[:, 1]))
    taps_dr, coeffs_dr = sdr.texel_terms(uv_dr, n_dr, _vec3(d)[0], _floats(R), T_dr, q)
    assert torch.equal(torch.stack([x.torch().long() for x in taps_dr], -1), taps)
    assert torch.allclose(torch.stack([_back(x) for x in coeffs_dr], -1), coeffs.detach(), atol=2e-6)
    dr.backward_from(_weighted(coeffs_dr, c))
    assert torch.allclose(_grads(n_parts), g_n, rtol=1e-4, atol=1e-5)
    assert torch.allclose(_back(dr.grad(T_dr))[0], g_T, rtol=1e-4)


# ---- A tensor temperature through the renderers ----

H, W = 16, 20


def _scene():
    t, f = icosphere(2)
    verts = t * torch.tensor([0.5, 0.4, 0.35])
    g = torch.Generator().manual_seed(5)
    tex = F.normalize(torch.randn(7, 8, 8, 4, generator=g), dim=-1)
    cam = Camera.from_pose(0.6, 0.3, 0.1, 5.0, H, W, focal=0.9 * W / (2 * 0.6 / 5.0))
    return verts, f, t, tex, cam, torch.randn(4, H, W, generator=g)


def _backends():
    out = ["raster"]
    if sdr is None:
        out.append(pytest.param("mitsuba", marks=pytest.mark.skip(reason=NO_DRJIT)))
    else:
        out.append("mitsuba")
    return out


@pytest.mark.parametrize("verb", ["render", "similarity"])
@pytest.mark.parametrize("backend", _backends())
def test_a_tensor_temperature_setting_gets_its_gradient(backend, verb):
    """The rendered features (and the plain similarity, linear in them) are smooth functions of T
    at fixed samples (T moves no edge): the autograd gradient equals central differences to
    float32 rounding (step 0.05: the curvature error O(h^2) is far below it). For the Mitsuba
    backend this is the temperature as an attached Dr.Jit input of the bridge."""
    verts, faces, template, tex, cam, w = _scene()
    fmap, beta = F.normalize(w, dim=0), F.normalize(torch.ones(4), dim=0)
    fixed = dict(soft=False) if backend == "raster" else dict(spp=4, vary_seed=False)

    def loss_at(t):
        r = make_renderer(backend, H, W, temperature=t, **fixed)
        if verb == "render":
            return (r.render(verts, faces, template, tex, cam).features * w).sum()
        return r.similarity(verts, faces, template, tex, cam, fmap, beta, mode="plain").loss * 1e3

    T = torch.tensor(4.0, requires_grad=True)
    loss = loss_at(T)
    (grad,) = torch.autograd.grad(loss, T)
    h = 0.05
    fd = (float(loss_at(4.0 + h)) - float(loss_at(4.0 - h))) / (2 * h)
    value = float(loss.detach())
    assert abs(value - float(loss_at(4.0))) < 1e-4 * max(1.0, abs(value))  # the tensor is the float
    # float32 rounding of the loss (~1e-6 of its ~10) over the step 2h: ~1e-4 absolute.
    assert abs(float(grad) - fd) < 1e-3 * abs(fd) + 2e-4, (float(grad), fd)
    assert abs(fd) > 0.01  # T matters for this scene

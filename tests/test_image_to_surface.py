"""The image-to-surface transformation (ntdm.image_to_surface): coverage, averaging, seams, gradients."""
import math

import numpy as np
import pytest
import torch

from ntdm.image_to_surface import image_to_surface


def _bilinear_blend(f, s, t):
    """f [C, 2, 2] pixel features (rows, cols); (s along columns, t along rows)."""
    return (1 - s) * (1 - t) * f[:, 0, 0] + s * (1 - t) * f[:, 0, 1] + s * t * f[:, 1, 1] + (1 - s) * t * f[:, 1, 0]


def _square_fragment(u0, v0, side):
    """A 2x2 uv fragment mapping the pixel square onto the uv square [u0, u0+side] x [v0, v0+side]."""
    return torch.tensor([[[u0, v0], [u0 + side, v0]], [[u0, v0 + side], [u0 + side, v0 + side]]],
                        dtype=torch.float64)


def _warped_fragment(H, W, seed):
    """A smooth, fold-free uv fragment: an affine map of the pixel grid plus a gentle warp."""
    g = torch.Generator().manual_seed(seed)
    r, c = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    u = 0.2 + 0.09 * c + 0.02 * r + 0.004 * torch.sin(1.3 * r + float(torch.rand(1, generator=g)))
    v = 0.15 + 0.08 * r - 0.015 * c + 0.004 * torch.cos(0.7 * c)
    return torch.stack([u, v], -1)


def test_fully_visible_quad_covers_exactly_the_texel_centres_inside_with_bilinear_values():
    q = 16
    uv = _square_fragment(0.1, 0.1, 0.5)
    f = torch.randn(3, 2, 2, dtype=torch.float64)
    out = image_to_surface(f, uv, torch.ones(2, 2, dtype=torch.bool), q, max_extent=0.9)
    centres = (torch.arange(q, dtype=torch.float64) + 0.5) / q
    inside = (centres >= 0.1) & (centres <= 0.6)
    assert torch.equal(out.mask, inside[:, None] & inside[None, :])
    for r_, c_ in [(2, 2), (5, 3), (9, 9), (4, 8)]:
        s = (float(centres[c_]) - 0.1) / 0.5
        t = (float(centres[r_]) - 0.1) / 0.5
        assert torch.allclose(out.features[r_, c_], _bilinear_blend(f, s, t), atol=1e-12)
    assert torch.all(out.count[out.mask] == 1) and torch.all(out.features[~out.mask] == 0)


def test_quads_with_an_off_object_corner_are_skipped():
    uv = _square_fragment(0.1, 0.1, 0.5)
    hit = torch.ones(2, 2, dtype=torch.bool)
    hit[1, 0] = False
    out = image_to_surface(torch.randn(3, 2, 2, dtype=torch.float64), uv, hit, 16, max_extent=0.9)
    assert not out.mask.any()


def test_overlapping_quads_are_averaged():
    # Pixels (0, 0..1) and (0, 3..4) form two quads over the same uv square; column 2 is off-object.
    q = 16
    sq = _square_fragment(0.2, 0.2, 0.15)
    uv = torch.zeros(2, 5, 2, dtype=torch.float64)
    uv[:, 0:2], uv[:, 3:5] = sq, sq
    hit = torch.ones(2, 5, dtype=torch.bool)
    hit[:, 2] = False
    f = torch.randn(4, 2, 5, dtype=torch.float64)
    out = image_to_surface(f, uv, hit, q)
    assert out.mask.sum() > 0 and torch.all(out.count[out.mask] == 2)
    centres = (torch.arange(q, dtype=torch.float64) + 0.5) / q
    for r_, c_ in out.mask.nonzero().tolist():
        s = (float(centres[c_]) - 0.2) / 0.15
        t = (float(centres[r_]) - 0.2) / 0.15
        expected = 0.5 * (_bilinear_blend(f[:, :, 0:2], s, t) + _bilinear_blend(f[:, :, 3:5], s, t))
        assert torch.allclose(out.features[r_, c_], expected, atol=1e-12)


def test_quads_across_the_u_seam_are_skipped_and_the_same_quad_away_from_it_is_not():
    # u jumps 0.95 -> 0.05 across the seam: the quad's u extent is 0.9 > 0.2.
    seam = torch.tensor([[[0.95, 0.4], [0.05, 0.4]], [[0.95, 0.5], [0.05, 0.5]]], dtype=torch.float64)
    hit = torch.ones(2, 2, dtype=torch.bool)
    f = torch.randn(2, 2, 2, dtype=torch.float64)
    assert not image_to_surface(f, seam, hit, 64).mask.any()
    inland = seam.clone()
    inland[..., 0] = torch.tensor([[0.45, 0.55], [0.45, 0.55]], dtype=torch.float64)
    assert image_to_surface(f, inland, hit, 64).mask.sum() > 0


def test_folded_quad_is_skipped():
    # Corners b and c swapped: a self-intersecting ("bow-tie") quadrilateral has no inverse map.
    uv = torch.tensor([[[0.1, 0.1], [0.3, 0.3]], [[0.1, 0.3], [0.3, 0.1]]], dtype=torch.float64)
    out = image_to_surface(torch.randn(2, 2, 2, dtype=torch.float64), uv, torch.ones(2, 2, dtype=torch.bool), 32)
    assert not out.mask.any()


def test_batch_gives_the_same_result_as_one_image_at_a_time():
    f = torch.randn(2, 3, 6, 7, dtype=torch.float64)
    uv = torch.stack([_warped_fragment(6, 7, 0), _warped_fragment(6, 7, 1)])
    hit = torch.rand(2, 6, 7, generator=torch.Generator().manual_seed(3)) > 0.2
    both = image_to_surface(f, uv, hit, 32)
    for b in range(2):
        one = image_to_surface(f[b], uv[b], hit[b], 32)
        assert torch.equal(one.mask, both.mask[b])
        assert torch.allclose(one.features, both.features[b], atol=1e-12)


def _quilez_inverse_bilinear(p, a, b, c, d):
    """Closed-form inverse of P(s,t) = a + s e + t f + s t g (Inigo Quilez), numpy, independent of the
    Newton solver under test. Returns (s, t) or None when p is outside the quad."""
    e, f_, g, h = b - a, d - a, a - b + c - d, p - a
    cross = lambda x, y: x[0] * y[1] - x[1] * y[0]  # noqa: E731
    k2, k1, k0 = cross(g, f_), cross(e, f_) + cross(h, g), cross(h, e)
    if abs(k2) < 1e-12:
        roots = [-k0 / k1]
    else:
        disc = k1 * k1 - 4 * k0 * k2
        if disc < 0:
            return None
        roots = [(-k1 - math.sqrt(disc)) / (2 * k2), (-k1 + math.sqrt(disc)) / (2 * k2)]
    for t in roots:
        den = e + g * t
        i = int(np.argmax(np.abs(den)))
        s = (h[i] - f_[i] * t) / den[i]
        if -1e-9 <= s <= 1 + 1e-9 and -1e-9 <= t <= 1 + 1e-9:
            return s, t
    return None


def _slow_reference(features, uv, hit, q, max_extent=0.2):
    """Loop over quads and texels, as the paper's description reads."""
    C, H, W = features.shape
    acc = np.zeros((q, q, C))
    cnt = np.zeros((q, q))
    F_, U = features.numpy(), uv.numpy() * q - 0.5
    for i in range(H - 1):
        for j in range(W - 1):
            pix = [(i, j), (i, j + 1), (i + 1, j + 1), (i + 1, j)]
            if not all(hit[p] for p in pix):
                continue
            corners = [U[p] for p in pix]
            if (np.ptp(corners, axis=0) > max_extent * q).any():
                continue
            for r_ in range(q):
                for c_ in range(q):
                    st = _quilez_inverse_bilinear(np.array([c_, r_], float), *corners)
                    if st is None:
                        continue
                    s, t = st
                    w = [(1 - s) * (1 - t), s * (1 - t), s * t, (1 - s) * t]
                    acc[r_, c_] += sum(wk * F_[:, p[0], p[1]] for wk, p in zip(w, pix))
                    cnt[r_, c_] += 1
    out = acc / np.maximum(cnt, 1)[..., None]
    return torch.from_numpy(out), torch.from_numpy(cnt)


def _assert_matches_reference(f, uv, hit, q):
    out = image_to_surface(f, uv, hit, q)
    ref, cnt = _slow_reference(f, uv, hit, q)
    assert out.mask.sum() > 50
    assert torch.equal(out.count, cnt)
    assert torch.allclose(out.features, ref, atol=1e-9)


def test_matches_a_slow_per_texel_reference():
    H, W, q = 5, 6, 24
    uv = _warped_fragment(H, W, 7)
    hit = torch.ones(H, W, dtype=torch.bool)
    hit[4, 0] = hit[0, 5] = False
    f = torch.randn(3, H, W, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    _assert_matches_reference(f, uv, hit, q)


@pytest.mark.slow
def test_matches_the_slow_reference_on_a_larger_fragment_with_seams_and_holes():
    H, W, q = 9, 10, 48
    uv = _warped_fragment(H, W, 11)
    uv[..., 0] = torch.remainder(uv[..., 0] + 0.55, 1.0)  # moves the seam into the fragment
    hit = torch.rand(H, W, generator=torch.Generator().manual_seed(5)) > 0.15
    f = torch.randn(2, H, W, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    _assert_matches_reference(f, uv, hit, q)


def test_gradients_to_features_and_uv_match_central_finite_differences():
    H, W, q = 4, 5, 32
    uv0 = _warped_fragment(H, W, 2)
    hit = torch.ones(H, W, dtype=torch.bool)
    g = torch.Generator().manual_seed(4)
    f0 = torch.randn(3, H, W, dtype=torch.float64, generator=g)
    weights = torch.randn(q, q, 3, dtype=torch.float64, generator=g)

    def loss(f, uv):
        return (image_to_surface(f, uv, hit, q).features * weights).sum()

    f = f0.clone().requires_grad_(True)
    uv = uv0.clone().requires_grad_(True)
    loss(f, uv).backward()
    base = image_to_surface(f0, uv0, hit, q).count
    eps = 1e-6
    # The loss is linear in the features: FD are exact up to rounding.
    for idx in [(0, 0, 0), (1, 2, 3), (2, 3, 4), (0, 1, 2)]:
        d = torch.zeros_like(f0)
        d[idx] = eps
        fd = (loss(f0 + d, uv0) - loss(f0 - d, uv0)) / (2 * eps)
        assert abs(float(fd) - float(f.grad[idx])) < 1e-6 * max(1.0, abs(float(fd)))
    checked = 0
    for idx in [(1, 1, 0), (1, 1, 1), (2, 3, 0), (0, 2, 1), (3, 4, 0), (2, 2, 1)]:
        d = torch.zeros_like(uv0)
        d[idx] = eps
        # FD are only meaningful where the perturbation leaves the coverage unchanged.
        if not (torch.equal(image_to_surface(f0, uv0 + d, hit, q).count, base)
                and torch.equal(image_to_surface(f0, uv0 - d, hit, q).count, base)):
            continue
        fd = (loss(f0, uv0 + d) - loss(f0, uv0 - d)) / (2 * eps)
        # Smooth in uv at fixed coverage: central FD error O(eps^2 * curvature), rounding O(1e-16/eps).
        assert abs(float(fd) - float(uv.grad[idx])) < 1e-5 * max(1.0, abs(float(fd))), idx
        assert abs(float(uv.grad[idx])) > 1e-3  # the uv gradient is not trivially zero
        checked += 1
    assert checked >= 4


def test_rejects_mismatched_shapes_with_a_clear_error():
    with pytest.raises(ValueError, match="uv"):
        image_to_surface(torch.zeros(3, 4, 5), torch.zeros(4, 4, 2), torch.ones(4, 5, dtype=torch.bool), 8)
    with pytest.raises(ValueError, match="hit"):
        image_to_surface(torch.zeros(3, 4, 5), torch.zeros(4, 5, 2), torch.ones(4, 5), 8)

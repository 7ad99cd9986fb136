"""View-bin coefficients and texture addressing (ntdm.textures), the reference both backends use."""
import math

import torch

from ntdm.textures import bin_rotations, sample_texture, shade, view_coefficients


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
    n = torch.nn.functional.normalize(torch.randn(10, 3), dim=-1)
    assert torch.allclose(shade(tex, uv, n, -n), sample_texture(tex, uv)[:, 0])

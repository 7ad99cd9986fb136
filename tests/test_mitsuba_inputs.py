"""Bad input, empty views, batching and the similarity contract of the Mitsuba backend.

Settings (C = 8, 7 bins, q = 16, spp 16 / sppp 8) match the gradient tests so that kernels are shared.
"""
import pytest
import torch
import torch.nn.functional as F
from _mitsuba_helpers import H, W, camera, ellipsoid, smooth_texture

from ntdm.camera import Camera
from ntdm.renderer import make_renderer

C = 8


@pytest.fixture(scope="module")
def parts():
    template, faces, verts = ellipsoid(2)
    return template, faces, verts, smooth_texture(7, 16, C), camera()


@pytest.fixture(scope="module")
def renderer():
    return make_renderer("mitsuba", H, W, spp=16, sppp=8)


@pytest.mark.parametrize("change,match", [
    (lambda v, f, u, t: (v[:, :2], f, u, t), "verts: expected shape"),
    (lambda v, f, u, t: (v.long(), f, u, t), "verts: expected a floating-point"),
    (lambda v, f, u, t: (v.index_fill(0, torch.tensor([3]), float("nan")), f, u, t), "verts: expected finite"),
    (lambda v, f, u, t: (v, f[:0], u, t), "faces: expected at least one face"),
    (lambda v, f, u, t: (v, f.float(), u, t), "faces: expected an int64 \\(or int32\\) tensor"),
    (lambda v, f, u, t: (v, f, u[:, :2] * 3.0, t), r"template: expected uv values in \[0, 1\]"),
    (lambda v, f, u, t: (v, f, u[:-1], t), "template: expected shape"),
    (lambda v, f, u, t: (v, f, u, t[..., 0]), "texture: expected shape"),
])
def test_bad_input_names_the_argument(renderer, parts, change, match):
    template, faces, verts, tex, cam = parts
    v, f, u, t = change(verts, faces, template, tex)
    with pytest.raises(ValueError, match=match):
        renderer.render(v, f, u, t, cam)


def test_texture_channels_must_match_the_feature_map(renderer, parts):
    template, faces, verts, tex, cam = parts
    fmap = F.normalize(torch.randn(C + 1, H, W), dim=0)
    with pytest.raises(ValueError, match="texture: expected 9 channels"):
        renderer.similarity(verts, faces, template, tex, cam, fmap, F.normalize(torch.randn(C + 1), dim=0))


def test_camera_of_another_image_size_and_unknown_settings_are_refused(renderer, parts):
    template, faces, verts, tex, _ = parts
    with pytest.raises(ValueError, match="camera: expected image size"):
        renderer.render(verts, faces, template, tex, Camera.from_pose(0.0, 0.0, 0.0, 5.0, H + 1, W))
    with pytest.raises(ValueError, match="unknown settings"):
        make_renderer("mitsuba", H, W, spp_interior=3)
    with pytest.raises(ValueError, match="mode"):
        renderer.similarity(verts, faces, template, tex, parts[4], torch.zeros(C, H, W), torch.zeros(C), mode="min")


def test_object_outside_the_view_gives_empty_mask_and_zero_gradient(renderer, parts):
    template, faces, verts, tex, cam = parts
    shift = torch.zeros(3, requires_grad=True)
    far_left = verts + torch.tensor([40.0, 0.0, 0.0]) + shift  # ~30 image widths off to the side
    bg = torch.full((C,), 0.25)
    out = renderer.render(far_left, faces, template, tex, cam, background=bg)
    assert float(out.mask.detach().abs().max()) == 0.0 and not bool((out.face >= 0).any())
    assert torch.allclose(out.features, bg[:, None, None].expand(C, H, W))
    (out.features.sum() + out.mask.sum()).backward()
    assert torch.equal(shift.grad, torch.zeros(3))


def test_batched_verts_and_cameras_give_a_leading_batch_dimension(parts):
    template, faces, verts, tex, _ = parts
    r = make_renderer("mitsuba", H, W, spp=16, sppp=8, vary_seed=False)
    cams = Camera.from_pose(torch.tensor([0.4, -1.0]), 0.25, 0.1, 5.0, H, W, focal=camera().focal)
    out = r.render(verts, faces, template, tex, cams)
    assert out.features.shape == (2, C, H, W) and out.mask.shape == (2, H, W) and out.face.shape == (2, H, W)
    single = r.render(verts, faces, template, tex, cams.index(1))
    assert torch.allclose(out.features[1], single.features, atol=1e-5)
    assert torch.equal(out.face[1], single.face)


@pytest.mark.parametrize("channels", [C, 13])  # 13: stored padded to 16 (two channel packets)
def test_similarity_is_the_dot_product_of_features_and_beats_the_background(parts, channels):
    template, faces, verts, _, cam = parts
    tex = smooth_texture(7, 16, channels)
    r = make_renderer("mitsuba", H, W, spp=16, sppp=8, vary_seed=False)
    g = torch.Generator().manual_seed(3)
    fmap = F.normalize(torch.randn(channels, H, W, generator=g), dim=0)
    beta = F.normalize(torch.randn(channels, generator=g), dim=0)
    feats = r.render(verts, faces, template, tex, cam, background=beta).features
    plain = r.similarity(verts, faces, template, tex, cam, fmap, beta, mode="plain")
    # The box filter is linear: the average of f.F' is f.(average of F'), with the same samples.
    assert torch.allclose(plain.score, (fmap * feats).sum(0), atol=1e-4)
    best = r.similarity(verts, faces, template, tex, cam, fmap, beta, mode="max")
    assert bool((best.score >= plain.score - 1e-5).all())
    off = best.mask == 0
    assert torch.allclose(best.score[off], (fmap * beta[:, None, None]).sum(0)[off], atol=1e-5)
    assert torch.allclose(best.loss, 1 - best.score.mean())
    hit = r.gbuffer(verts, faces, template, cam).hit
    assert bool((best.foreground <= hit).all()) and 0 < int(best.foreground.sum()) < int(hit.sum())


@pytest.mark.parametrize("loss", ["features", "similarity"])
def test_repeated_render_gives_the_same_values_and_gradients(parts, loss):
    """Same seed, same inputs: the same value and vertex gradient, interior and silhouette terms,
    up to the order of the threads' atomic additions into a pixel (float32 rounding: 1e-5 of the
    gradient's norm). (A compaction that scattered hit values back into the off-object array was
    read by the silhouette pass's AD graph before the scatter ran: the gradient's norm varied
    between 0.022 and 0.048 over repeats of one render.)"""
    template, faces, verts, tex, cam = parts
    g = torch.Generator().manual_seed(3)
    fmap = F.normalize(torch.randn(C, H, W, generator=g), dim=0)
    beta = F.normalize(torch.randn(C, generator=g), dim=0)
    w = torch.randn(C, H, W, generator=g)
    results = []
    for _ in range(4):
        r = make_renderer("mitsuba", H, W, spp=4, sppp=4, vary_seed=False)
        v = verts.clone().requires_grad_(True)
        if loss == "features":
            out = r.render(v, faces, template, tex, cam, beta)
            value = (out.features * w).sum() + out.mask.sum()
        else:
            value = r.similarity(v, faces, template, tex, cam, fmap, beta).loss
        value.backward()
        results.append((value.detach(), v.grad))
    assert float(results[0][1].abs().sum()) > 0
    value0, grad0 = results[0]
    for value, grad in results[1:]:
        assert abs(float(value - value0)) <= 1e-5 * abs(float(value0))
        assert float((grad - grad0).norm()) <= 1e-5 * float(grad0.norm())


def test_padded_channels_render_what_each_packet_renders_alone(parts):
    """C = 13 is stored as two packets of 8 (3 zero channels): every channel equals the render of
    a texture of its packet's channels alone (C <= 8, no padding), same samples."""
    template, faces, verts, _, cam = parts
    tex = smooth_texture(7, 16, 13, seed=4)
    beta = torch.linspace(-1.0, 1.0, 13)
    r = make_renderer("mitsuba", H, W, spp=16, sppp=8, vary_seed=False, texel_dtype="float32")
    whole = r.render(verts, faces, template, tex, cam, background=beta)
    first = r.render(verts, faces, template, tex[..., :8].contiguous(), cam, background=beta[:8])
    rest = r.render(verts, faces, template, tex[..., 8:].contiguous(), cam, background=beta[8:])
    assert whole.features.shape == (13, H, W)
    assert torch.allclose(whole.features, torch.cat([first.features, rest.features]), atol=1e-5)
    assert torch.equal(whole.mask, first.mask)


def test_float16_texels_move_features_by_at_most_their_rounding(parts):
    """Rounding a texel to float16 moves it by at most 2^-11 of its value; a pixel average is a
    convex combination of texels (coefficients sum to the coverage), so a feature moves by at most
    2^-11 max|Theta| (plus float32 rounding); gradients stay those of the rendered estimate."""
    template, faces, verts, _, cam = parts
    tex = smooth_texture(7, 16, 13, seed=4)
    out = {}
    for dtype in ("float16", "float32"):
        r = make_renderer("mitsuba", H, W, spp=16, sppp=8, vary_seed=False, texel_dtype=dtype)
        out[dtype] = r.render(verts, faces, template, tex, cam).features
    diff = (out["float16"] - out["float32"]).abs()
    bound = 2.0 ** -11 * float(tex.abs().max()) + 1e-5
    assert 0.0 < float(diff.max()) <= bound
    # A texture beyond float16's range stays float32 (it would overflow to inf).
    big = make_renderer("mitsuba", H, W, spp=16, sppp=8, vary_seed=False)
    huge = big.render(verts, faces, template, tex * 1e5, cam).features
    assert torch.isfinite(huge).all()
    assert torch.allclose(huge, out["float32"] * 1e5, rtol=1e-5, atol=1e-5 * 1e5 * 1e-3)


def test_texel_dtype_setting_is_checked():
    with pytest.raises(ValueError, match="texel_dtype"):
        make_renderer("mitsuba", H, W, texel_dtype="bfloat16")


def _similarity_grad(r, verts, faces, template, tex, cam, fmap, beta, between=None):
    """(loss, d loss / d verts) of one similarity; ``between``: verts rendered into the same
    scene after the forward pass and before the backward pass."""
    v = verts.clone().requires_grad_(True)
    out = r.similarity(v, faces, template, tex, cam, fmap, beta)
    if between is not None:
        r.similarity(between, faces, template, tex, cam, fmap, beta)
    out.loss.backward()
    return out.loss.detach(), v.grad


def test_similarity_gradient_is_the_same_from_the_forward_graph_the_backward_render_and_a_batch(parts):
    """A lone hypothesis traverses the attached graph of its forward pass; when another render
    came in between (or in a batch) the backward pass renders it again. Same samples: the same
    gradient to float rounding, by linearity of the pixel average in the incoming gradient."""
    template, faces, verts, tex, cam = parts
    g = torch.Generator().manual_seed(5)
    fmap = F.normalize(torch.randn(C, H, W, generator=g), dim=0)
    beta = F.normalize(torch.randn(C, generator=g), dim=0)
    r = make_renderer("mitsuba", H, W, spp=16, sppp=8, vary_seed=False)
    loss_graph, g_graph = _similarity_grad(r, verts, faces, template, tex, cam, fmap, beta)
    loss_again, g_again = _similarity_grad(r, verts, faces, template, tex, cam, fmap, beta, between=verts * 1.1)
    assert float(g_graph.abs().max()) > 0.01
    assert torch.allclose(loss_graph, loss_again, atol=1e-6)
    assert torch.allclose(g_graph, g_again, rtol=1e-4, atol=1e-4 * float(g_graph.abs().max()))
    v2 = torch.stack([verts, verts * 1.1]).requires_grad_(True)
    cams = Camera.from_pose(torch.tensor([cam.azimuth.item()] * 2), cam.elevation.item(), cam.theta.item(),
                            cam.distance.item(), H, W, focal=cam.focal, principal=cam.principal)
    batch = r.similarity(v2, faces, template, tex, cams, fmap, beta)
    batch.loss[0].backward()
    assert torch.allclose(v2.grad[0], g_graph, rtol=1e-4, atol=1e-4 * float(g_graph.abs().max()))
    assert float(v2.grad[1].abs().max()) == 0.0


def test_similarity_without_foreground_skips_it_and_scores_the_same(parts):
    template, faces, verts, tex, cam = parts
    g = torch.Generator().manual_seed(6)
    fmap = F.normalize(torch.randn(C, H, W, generator=g), dim=0)
    beta = F.normalize(torch.randn(C, generator=g), dim=0)
    r = make_renderer("mitsuba", H, W, spp=16, sppp=8, vary_seed=False)
    full = r.similarity(verts, faces, template, tex, cam, fmap, beta)
    bare = r.similarity(verts, faces, template, tex, cam, fmap, beta, foreground=False)
    assert full.foreground is not None and bare.foreground is None
    assert torch.equal(full.score, bare.score) and torch.equal(full.mask, bare.mask)

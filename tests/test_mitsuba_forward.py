"""Forward renders of the Mitsuba backend against references that are not our integrator."""
import numpy as np
import pytest
import torch
from _mitsuba_helpers import H, W, angle_deg, camera, ellipsoid, smooth_texture, trimesh_cast

from ntdm.renderer import make_renderer
from ntdm.shading import polar_uv

PRINCIPAL = [W / 2 + 2.3, H / 2 - 1.7]  # off-centre, so a sign error in the principal point shows


@pytest.fixture(scope="module")
def scene():
    template, faces, verts = ellipsoid(3)
    cam = camera(principal=PRINCIPAL)
    return template, faces, verts, cam


def test_hit_mask_matches_a_trimesh_ray_cast(scene):
    template, faces, verts, cam = scene
    g = make_renderer("mitsuba", H, W).gbuffer(verts, faces, template, cam)
    ref, loc, tri, ray = trimesh_cast(verts, faces, cam)
    # Pixel centres closer than float precision to an edge may go either way: allow a handful.
    assert int((g.hit.numpy() != ref).sum()) <= 2
    assert ref.sum() > 200  # the object is really in view


def test_coverage_equals_supersampled_ray_cast(scene):
    template, faces, verts, cam = scene
    r = make_renderer("mitsuba", H, W, spp=16, sppp=8)  # the gradient tests' settings: shared kernels
    mask = r.render(verts, faces, template, smooth_texture(7, 16, 8), cam).mask
    ref, *_ = trimesh_cast(verts, faces, cam, sub=4)
    err = (mask - torch.as_tensor(ref, dtype=torch.float32)).abs()
    # Stratified-jittered vs regular 4x4 estimates of an edge pixel differ by a few of 16 samples.
    assert float(err.max()) < 0.26
    assert abs(float(mask.sum()) - ref.sum()) < 0.01 * ref.sum()


def test_gbuffer_uv_normal_depth_face_match_the_ray_cast(scene):
    template, faces, verts, cam = scene
    g = make_renderer("mitsuba", H, W).gbuffer(verts, faces, template, cam)
    _, loc, tri, ray = trimesh_cast(verts, faces, cam)
    loc = torch.as_tensor(loc, dtype=torch.float32)
    rows, cols = ray // W, ray % W
    ok = g.hit[rows, cols]
    assert (g.face[rows, cols][ok] == torch.as_tensor(tri)[ok]).float().mean() > 0.98
    depth_ref = -cam.to_view(loc)[:, 2]
    assert torch.allclose(g.depth[rows, cols][ok], depth_ref[ok], atol=1e-4)
    # uv: the polar uv of the interpolated template position, i.e. of the hit point scaled back to
    # the unit sphere (the ellipsoid is a linear map of it), away from the u seam.
    axes = torch.tensor([0.55, 0.45, 0.35])
    uv_ref = polar_uv(loc / axes)
    uv = g.uv[rows, cols]
    away = ok & ((uv_ref[:, 0] - 0.5).abs() < 0.45)
    assert float((uv[away] - uv_ref[away]).abs().max()) < 5e-3
    # Smooth normals (object frame) stay within a few degrees of the ellipsoid's true normal.
    n_true = loc / axes**2
    assert float(angle_deg(g.normal[rows, cols][ok], n_true[ok]).max()) < 4.0
    assert bool((g.face[~g.hit] == -1).all()) and float(g.depth[~g.hit].abs().max()) == 0.0


def _stock_render(verts_cam: np.ndarray, faces: np.ndarray, uv: np.ndarray, tex: np.ndarray, cam, spp: int,
                  tmp_path) -> np.ndarray:
    """Mitsuba's stock path tracer (max_depth 1) of the same mesh as an area emitter whose radiance
    is the texture: the directly seen radiance is the texture at the interpolated uv."""
    import trimesh

    from ntdm.mi_integrator.scene import mi, sensor_dict

    path = str(tmp_path / "stock.ply")
    # Stored as is: Mitsuba's bitmap puts v = 0 at row 0, as ntdm.shading does.
    trimesh.Trimesh(verts_cam, faces, process=False, visual=trimesh.visual.TextureVisuals(uv=uv)).export(path)
    radiance = {"type": "bitmap", "bitmap": mi.Bitmap(tex.astype(np.float32)), "raw": True,
                "filter_type": "bilinear", "wrap_mode": "clamp"}
    px, py = (float(x) for x in cam.principal)
    scene = mi.load_dict({"type": "scene", "sensor": sensor_dict(H, W, cam.focal, (px, py)),
                          "integrator": {"type": "path", "max_depth": 1},
                          "shape": {"type": "ply", "filename": path, "face_normals": True,
                                    "emitter": {"type": "area", "radiance": radiance}}})
    return np.array(mi.render(scene, spp=spp, seed=3))


def test_plain_texture_equals_mitsuba_stock_emitter_rendering(scene, tmp_path):
    template, faces, verts, cam = scene
    q = 8
    tex = smooth_texture(1, q, 3, seed=5).clamp_min(0.05)  # [1, q, q, 3], radiance must be >= 0
    # Per-vertex uv inside (0.1, 0.9): away from the u wrap, interpolated linearly by both.
    uv = (0.5 + 0.4 * template[:, [0, 2]]).float()
    ours = make_renderer("mitsuba", H, W, spp=64).render(verts, faces, uv, tex, cam).features  # [3, H, W]
    v_cam = cam.to_view(verts).detach().numpy()
    stock = torch.as_tensor(_stock_render(v_cam, faces.numpy(), uv.numpy(), tex[0].numpy(), cam, 256, tmp_path))
    stock = stock[..., :3].permute(2, 0, 1)
    assert float(stock.sum()) > 100.0
    diff = (ours - stock).abs()
    # Both are box-filtered pixel averages of the same radiance; they differ by Monte-Carlo noise:
    # inside, the texture's variation within a pixel (a texel spans ~4 pixels, values 0.05-2);
    # at the edges also the coverage (1/8 - 1/16 of a stratified pixel).
    inner = torch.as_tensor(trimesh_cast(verts, faces, cam, sub=4)[0] == 1.0)
    assert float(diff[:, inner].max()) < 0.06
    assert float(diff.max()) < 0.4
    assert float(diff.mean()) < 0.01


def test_view_binned_features_match_the_torch_reference(scene):
    """7 bins: the pixel averages equal ntdm.shading.shade_reference at the pixel centre's uv/normal/view
    direction up to the field's variation inside a pixel (second order for a smooth field)."""
    from ntdm.shading import shade_reference

    template, faces, verts, cam = scene
    tex = smooth_texture(7, 16, 4, seed=2) + 2.0 * torch.arange(7.0)[:, None, None, None]  # distinct bins
    out = make_renderer("mitsuba", H, W, spp=64, sppp=1).render(verts, faces, template, tex, cam)
    inner = torch.as_tensor(trimesh_cast(verts, faces, cam, sub=4)[0] == 1.0)
    hit = out.face >= 0
    ref = torch.zeros_like(out.features)
    ref[:, hit] = shade_reference(tex, out.uv[hit], out.normal[hit], -cam.ray_directions()[hit], 5.0).T
    err = (ref - out.features).abs()[:, inner].flatten()
    assert float(out.features[:, inner].std()) > 1.0  # the bins really differ across the object
    # Values span ~3.5-10; near the rim the bins' weights change within a pixel (T = 5), so the
    # tail is wider than the bulk: 0.1 % of the centre-vs-average differences reach ~0.5.
    assert float(err.median()) < 0.01 and float(torch.quantile(err, 0.9)) < 0.03
    assert float(torch.quantile(err, 0.99)) < 0.15

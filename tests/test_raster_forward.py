"""Raster backend forward: fragments against an independent numpy ray cast, coverage, batching."""
import math

import numpy as np
import pytest
import torch
from _raster_threads import one_thread  # noqa: F401  (autouse fixture)

from ntdm.camera import Camera
from ntdm.raster.rasterize import rasterize
from ntdm.renderer import make_renderer
from ntdm.shading import polar_uv, shade_reference
from ntdm.template import icosphere

H, W = 40, 50
FOCAL = 3000.0 / 16


def _bumpy(level: int = 2) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(verts, faces, template): an ellipsoidal icosphere with a smooth bump, longest extent ~1."""
    t, f = icosphere(level)
    bump = 1.0 + 0.25 * torch.exp(-((t - torch.tensor([0.6, -0.6, 0.5])) ** 2).sum(-1) / 0.2)
    v = t * bump[:, None] * torch.tensor([0.5, 0.35, 0.3])
    return v, f, t


def _camera(a=0.4, e=0.3, th=0.1, h=H, w=W, focal=FOCAL) -> Camera:
    return Camera.from_pose(a, e, th, 5.0, h, w, focal=focal, principal=[w / 2 + 1.3, h / 2 - 0.7])


def _ray_cast(verts: np.ndarray, faces: np.ndarray, origin: np.ndarray, dirs: np.ndarray):
    """Moller-Trumbore of every ray [P, 3] against every face: (t [P], face [P] or -1, bary [P, 3])."""
    v0, v1, v2 = (verts[faces[:, k]] for k in range(3))
    e1, e2 = v1 - v0, v2 - v0  # [F, 3]
    pvec = np.cross(dirs[:, None], e2[None])  # [P, F, 3]
    det = (e1[None] * pvec).sum(-1)
    inv = 1.0 / np.where(np.abs(det) < 1e-15, np.nan, det)
    s = origin - v0  # [F, 3]
    u = (s[None] * pvec).sum(-1) * inv
    qvec = np.cross(s, e1)  # [F, 3]
    v = (dirs[:, None] * qvec[None]).sum(-1) * inv
    t = (e2 * qvec).sum(-1)[None] * inv
    ok = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    t = np.where(ok, t, np.inf)
    face = np.argmin(t, 1)
    tmin = t[np.arange(len(t)), face]
    hit = np.isfinite(tmin)
    bu, bv = u[np.arange(len(t)), face], v[np.arange(len(t)), face]
    bary = np.stack([1 - bu - bv, bu, bv], -1)
    return tmin, np.where(hit, face, -1), bary


def _vertex_normals_np(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Angle-weighted vertex normals, written out independently of the backend."""
    n = np.zeros_like(verts)
    for tri in faces:
        p = verts[tri]
        fn = np.cross(p[1] - p[0], p[2] - p[0])
        fn /= np.linalg.norm(fn)
        for k in range(3):
            a, b = p[(k + 1) % 3] - p[k], p[(k + 2) % 3] - p[k]
            n[tri[k]] += fn * math.acos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))
    return n / np.linalg.norm(n, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def scene():
    v, f, t = _bumpy()
    cam = _camera()
    dirs = cam.ray_directions().reshape(-1, 3).double().numpy()
    origin = cam.center().double().numpy()
    tmin, face, bary = _ray_cast(v.double().numpy(), f.numpy(), origin, dirs)
    return dict(v=v, f=f, t=t, cam=cam, dirs=dirs, origin=origin, tmin=tmin, face=face, bary=bary)


def test_hard_fragments_match_a_numpy_ray_cast(scene):
    g = make_renderer("raster", H, W).gbuffer(scene["v"], scene["f"], scene["t"], scene["cam"])
    face_ref = scene["face"].reshape(H, W)
    hit_ref = face_ref >= 0
    assert 300 < hit_ref.sum() < H * W - 300  # the object is in view and not filling it
    # Pixel centres within float rounding of a silhouette edge may flip; allow a handful.
    assert (g.hit.numpy() != hit_ref).sum() <= 2
    both = g.hit.numpy() & hit_ref
    assert (g.face.numpy()[both] == face_ref[both]).mean() > 0.99


def test_depth_uv_and_normals_match_the_ray_cast(scene):
    g = make_renderer("raster", H, W).gbuffer(scene["v"], scene["f"], scene["t"], scene["cam"])
    face_ref = scene["face"].reshape(H, W)
    same = (g.face.numpy() == face_ref) & (face_ref >= 0)
    X = scene["origin"] + scene["tmin"][:, None] * scene["dirs"]  # [P, 3] hit points
    forward = scene["cam"].rotation().double().numpy()[2] * -1.0  # viewing axis, object frame
    depth_ref = ((X - scene["origin"]) @ forward).reshape(H, W)
    np.testing.assert_allclose(g.depth.numpy()[same], depth_ref[same], rtol=1e-5)
    faces = scene["f"].numpy()
    bary = scene["bary"]
    tpos = (bary[:, :, None] * scene["t"].double().numpy()[faces[np.maximum(scene["face"], 0)]]).sum(1)
    uv_ref = polar_uv(torch.as_tensor(tpos)).numpy().reshape(H, W, 2)
    du = np.abs(g.uv.numpy()[same] - uv_ref[same])
    du[:, 0] = np.minimum(du[:, 0], 1 - du[:, 0])  # u wraps
    assert du.max() < 1e-4
    vn = _vertex_normals_np(scene["v"].double().numpy(), faces)
    n_ref = (bary[:, :, None] * vn[faces[np.maximum(scene["face"], 0)]]).sum(1)
    n_ref = (n_ref / np.linalg.norm(n_ref, axis=1, keepdims=True)).reshape(H, W, 3)
    np.testing.assert_allclose(g.normal.numpy()[same], n_ref[same], atol=1e-4)
    assert (g.face.numpy()[~g.hit.numpy()] == -1).all() and (g.depth.numpy()[~g.hit.numpy()] == 0).all()


def test_hard_features_are_the_shaded_ray_cast_hit(scene):
    torch.manual_seed(0)
    tex = torch.randn(7, 32, 32, 6)
    out = make_renderer("raster", H, W, soft=False).render(scene["v"], scene["f"], scene["t"], tex, scene["cam"],
                                                           background=torch.full((6,), 0.25))
    face_ref = scene["face"].reshape(-1)
    same = (out.face.reshape(-1).numpy() == face_ref) & (face_ref >= 0)
    faces = scene["f"].numpy()
    bary = scene["bary"][same]
    corner = faces[face_ref[same]]
    tpos = (bary[:, :, None] * scene["t"].double().numpy()[corner]).sum(1)
    vn = _vertex_normals_np(scene["v"].double().numpy(), faces)
    n = (bary[:, :, None] * vn[corner]).sum(1)
    X = scene["origin"] + scene["tmin"][same, None] * scene["dirs"][same]
    d = scene["origin"] - X
    ref = shade_reference(tex, polar_uv(torch.as_tensor(tpos)).float(),
                          torch.nn.functional.normalize(torch.as_tensor(n), dim=-1).float(),
                          torch.nn.functional.normalize(torch.as_tensor(d), dim=-1).float())
    got = out.features.reshape(6, -1).T[torch.as_tensor(same)]
    assert torch.allclose(got, ref, atol=2e-3)
    off = ~out.mask.reshape(-1).bool()
    assert torch.allclose(out.features.reshape(6, -1).T[off], torch.full((int(off.sum()), 6), 0.25))


def _triangle():
    """(camera, verts, faces, projected area in px^2) of one triangle facing the camera (shoelace)."""
    cam = _camera(a=0.0, e=0.0, th=0.3)
    verts = torch.tensor([[-0.4, 0.0, -0.2], [0.45, 0.0, -0.3], [0.05, 0.0, 0.35]])
    pix, _ = cam.project(verts)
    x, y = pix[:, 0].double(), pix[:, 1].double()
    return cam, verts, torch.tensor([[0, 1, 2]]), 0.5 * abs(float((x * y.roll(-1) - x.roll(-1) * y).sum()))


def test_supersampled_hard_coverage_is_the_projected_area():
    cam, verts, faces, area = _triangle()
    pix, _ = cam.project(verts)
    perimeter = float((pix - pix.roll(-1, 0)).norm(dim=-1).sum())
    s = 8
    out = make_renderer("raster", H, W, soft=False, supersample=s, closed=False).render(
        verts, faces, polar_uv(verts), torch.zeros(1, 4, 4, 1), cam)
    # Each edge pixel's sample coverage is off by at most ~1/s of the pixel along the edge.
    assert abs(float(out.mask.sum()) - area) < perimeter / s


def test_soft_mask_follows_the_hard_coverage(scene):
    tex = torch.zeros(1, 4, 4, 1)
    args = (scene["v"], scene["f"], scene["t"], tex, scene["cam"])
    hard = make_renderer("raster", H, W, soft=False, supersample=8).render(*args).mask
    soft_r = make_renderer("raster", H, W, soft=True, sigma=0.2)
    soft = soft_r.render(*args).mask
    assert float(soft.min()) >= 0 and float(soft.max()) <= 1
    # Away from the rim the soft coverage saturates: 0 beyond the blur radius, ~1 well inside.
    inner = torch.nn.functional.max_pool2d((hard < 1).float()[None, None], 7, 1, 3)[0, 0] == 0
    outer = torch.nn.functional.max_pool2d(hard[None, None], 7, 1, 3)[0, 0] == 0
    assert float(soft[outer].max()) < 1e-3
    assert float(soft[inner].min()) > 0.9  # interior edges of the two layers dent it by <= 1/16


@pytest.mark.parametrize("sigma", [0.05, 0.2, 0.5])
def test_soft_coverage_of_one_triangle_keeps_its_area(sigma):
    # sigmoid(+-d^2/sigma) is odd about the edge, so along straight edges the soft mask gains outside
    # what it loses inside; only the three corners (within the blur radius r) deviate, by O(r^2).
    cam, verts, faces, area = _triangle()
    out = make_renderer("raster", H, W, soft=True, sigma=sigma, closed=False).render(
        verts, faces, polar_uv(verts), torch.zeros(1, 4, 4, 1), cam)
    r2 = sigma * math.log(1e4)  # squared blur radius
    assert abs(float(out.mask.sum()) - area) < 3 * r2


def test_batched_render_equals_single_renders(scene):
    torch.manual_seed(1)
    tex = torch.randn(7, 16, 16, 4)
    cams = Camera.from_pose(torch.tensor([0.4, -1.0, 2.5]), torch.tensor([0.3, 0.1, -0.2]),
                            torch.tensor([0.1, 0.0, -0.3]), torch.tensor([5.0, 4.5, 5.5]), H, W, focal=FOCAL)
    verts = torch.stack([scene["v"], scene["v"] * 1.1, scene["v"] * 0.9])
    r = make_renderer("raster", H, W)
    out = r.render(verts, scene["f"], scene["t"], tex, cams)
    assert out.features.shape == (3, 4, H, W) and out.mask.shape == (3, H, W) and out.uv.shape == (3, H, W, 2)
    for i in range(3):
        one = r.render(verts[i], scene["f"], scene["t"], tex, cams.index(i))
        for a, b in zip(out, one):
            assert torch.allclose(a[i], b, atol=1e-5)


def test_tiny_chunks_give_the_same_fragments(scene):
    cam = scene["cam"]
    pix, depth = cam.project(scene["v"][None])
    ref = rasterize(pix, depth, scene["f"], H, W)
    small = rasterize(pix, depth, scene["f"], H, W, chunk=50)
    assert torch.equal(ref.face, small.face)


def test_culled_soft_mask_is_the_mask_of_the_front_faces_alone(scene):
    from ntdm.raster.rasterize import front_facing

    tex = torch.zeros(1, 4, 4, 1)
    pix, _ = scene["cam"].project(scene["v"][None])
    front = scene["f"][front_facing(pix, scene["f"])[0]]
    assert 0 < len(front) < len(scene["f"])
    culled = make_renderer("raster", H, W, cull_backfaces=True).render(
        scene["v"], scene["f"], scene["t"], tex, scene["cam"]).mask
    alone = make_renderer("raster", H, W, closed=False).render(scene["v"], front, scene["t"], tex, scene["cam"]).mask
    assert torch.allclose(culled, alone, atol=1e-6)
    full = make_renderer("raster", H, W).render(scene["v"], scene["f"], scene["t"], tex, scene["cam"]).mask
    assert float(full.sum()) > float(culled.sum())  # the back layer adds coverage (the rim twice)


def test_per_vertex_uv_is_interpolated_linearly(scene):
    uv_v = polar_uv(scene["t"])  # [V, 2] given per vertex: interpolated as is, no per-sample polar map
    g = make_renderer("raster", H, W).gbuffer(scene["v"], scene["f"], uv_v, scene["cam"])
    face_ref = scene["face"].reshape(-1)
    same = (g.face.reshape(-1).numpy() == face_ref) & (face_ref >= 0)
    corner = scene["f"].numpy()[face_ref[same]]
    ref = (scene["bary"][same][:, :, None] * uv_v.double().numpy()[corner]).sum(1)
    np.testing.assert_allclose(g.uv.reshape(-1, 2).numpy()[same], ref, atol=1e-4)  # float32 barycentrics


@pytest.mark.parametrize("verb", ["render", "similarity"])
def test_a_backward_through_the_hard_mask_names_the_setting_and_the_features_still_have_gradients(scene, verb):
    """soft=False: the mask is a step function of the vertices. Its backward raises an error that
    names the setting and the two ways to a silhouette gradient; the features' (and the
    similarity's) interior gradients still reach the vertices; without a grad the mask is plain."""
    torch.manual_seed(0)
    tex = torch.randn(7, 16, 16, 4)
    r = make_renderer("raster", H, W, soft=False)
    verts = scene["v"].clone().requires_grad_(True)
    args = (verts, scene["f"], scene["t"], tex, scene["cam"])
    if verb == "render":
        out = r.render(*args)
        value = out.features.square().sum()
    else:
        out = r.similarity(*args, torch.nn.functional.normalize(torch.randn(4, H, W), dim=0), torch.zeros(4))
        value = out.loss
    with pytest.raises(RuntimeError, match=r"raster backend with soft=False: the hard coverage mask has no gradient.*"
                                           r"soft=True.*Mitsuba"):
        out.mask.sum().backward(retain_graph=True)
    (grad,) = torch.autograd.grad(value, verts)
    assert bool(torch.isfinite(grad).all()) and float(grad.abs().sum()) > 0
    plain = getattr(r, verb)(scene["v"], *args[1:], *(() if verb == "render" else
                                                        (torch.ones(4, H, W) / 2, torch.zeros(4))))
    assert not plain.mask.requires_grad
    assert torch.equal(plain.mask, out.mask.detach())

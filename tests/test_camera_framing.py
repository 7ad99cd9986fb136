"""Camera.framing: the focal length that makes an object's bounding sphere span a given fraction
of the image, checked against the sphere's exact outline and a rendered mask."""
import math

import pytest
import torch

from ntdm.camera import Camera
from ntdm.template import icosphere


def outline_points(radius: float, distance: float, camera: Camera, n: int = 64) -> torch.Tensor:
    """Points of the circle where the rays from the camera centre graze the sphere, object frame."""
    C = camera.center().double()
    axis = C / C.norm()  # towards the camera
    a = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    u = torch.linalg.cross(axis, a if abs(float(axis @ a)) < 0.9 else torch.tensor([1.0, 0, 0], dtype=torch.float64))
    u = u / u.norm()
    v = torch.linalg.cross(axis, u)
    t = torch.linspace(0, 2 * math.pi, n + 1, dtype=torch.float64)[:-1, None]
    # the tangent circle lies r^2/d from the centre towards the camera, with radius r sqrt(d^2-r^2)/d
    centre = axis * radius**2 / distance
    rad = radius * math.sqrt(distance**2 - radius**2) / distance
    return centre + rad * (torch.cos(t) * u + torch.sin(t) * v)


@pytest.mark.parametrize("radius, distance, fill, size", [(1.0, 5.0, 0.5, (80, 100)), (0.4, 3.0, 0.8, (64, 48)),
                                                          (2.0, 5.0, 1.0, (30, 30))])
def test_the_outline_spans_fill_of_the_shorter_side(radius, distance, fill, size):
    H, W = size
    cam = Camera.framing(radius, H, W, fill=fill, azimuth=0.7, elevation=0.3, theta=0.2, distance=distance)
    cam64 = Camera.from_pose(*(torch.tensor(x, dtype=torch.float64) for x in (0.7, 0.3, 0.2, distance)), H, W,
                             focal=cam.focal)
    px, _ = cam64.project(outline_points(radius, distance, cam64))
    r_px = (px - cam64.principal).norm(dim=-1)
    assert torch.allclose(r_px, torch.full_like(r_px, fill * min(H, W) / 2), rtol=1e-9)


def test_known_focal_of_a_unit_sphere_at_distance_five():
    # fill 0.5 of 80 px: outline radius 20 px = f / sqrt(24)
    assert Camera.framing(1.0, 80, 100).focal == pytest.approx(20 * math.sqrt(24), rel=1e-12)


def test_vertices_give_the_radius_of_their_largest_norm():
    verts, _ = icosphere(2)
    cam_v = Camera.framing(0.3 * verts, 40, 40, fill=0.6)
    cam_r = Camera.framing(0.3, 40, 40, fill=0.6)
    assert cam_v.focal == pytest.approx(cam_r.focal, rel=1e-6)


def test_the_pose_and_centre_are_kept():
    cam = Camera.framing(1.0, 40, 60, azimuth=1.0, elevation=0.2, theta=-0.1, distance=4.0)
    assert (float(cam.azimuth), float(cam.distance)) == pytest.approx((1.0, 4.0))
    assert cam.principal.tolist() == [30.0, 20.0]
    # the object origin projects onto the principal point
    uv, _ = cam.project(torch.zeros(1, 3))
    assert torch.allclose(uv[0], cam.principal, atol=1e-4)


@pytest.mark.parametrize("kwargs, match", [({"extent": 0.0}, "extent"), ({"extent": torch.zeros(3)}, "extent"),
                                           ({"fill": 1.5}, "fill"), ({"fill": 0}, "fill"),
                                           ({"distance": 0.5}, "distance")])
def test_bad_arguments_name_themselves(kwargs, match):
    args = {"extent": 1.0, "height": 32, "width": 32, "fill": 0.5, "distance": 5.0} | kwargs
    with pytest.raises(ValueError, match=match):
        Camera.framing(**args)


def test_a_rendered_mask_covers_the_outline_disc():
    """The hard raster mask of a level-4 sphere framed at fill 0.5 covers pi rho^2 pixels, less the
    inscribed polyhedron's shortfall (the icosphere's vertices lie on the sphere)."""
    from ntdm.renderer import make_renderer

    verts, faces = icosphere(4)
    cam = Camera.framing(1.0, 48, 48, fill=0.5, azimuth=0.3, elevation=0.1)
    r = make_renderer("raster", 48, 48, soft=False, supersample=4)
    gb = r.render(verts, faces, verts, torch.zeros(7, 8, 8, 2), cam)
    area = float(gb.mask.sum())
    rho = 0.5 * 48 / 2
    assert area == pytest.approx(math.pi * rho**2, rel=0.02)

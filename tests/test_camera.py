"""The PASCAL3D+/NeMo camera convention (ntdm.camera), checked against its formulas."""
import math

import numpy as np
import pytest
import torch

from ntdm.camera import Camera, angles_from_rotation, camera_center, pose_rotation, rotation_error


def _nemo_project(X, a, e, t, d, f, px, py):
    """PASCAL3D+ project_points_3d_to_2d, written out in numpy as the reference."""
    C = np.array([d * math.cos(e) * math.sin(a), -d * math.cos(e) * math.cos(a), d * math.sin(e)])
    az, el = a, math.pi / 2 - e
    Rz = np.array([[math.cos(-az), -math.sin(-az), 0], [math.sin(-az), math.cos(-az), 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, math.cos(-el), -math.sin(-el)], [0, math.sin(-el), math.cos(-el)]])
    R = Rx @ Rz
    P = np.diag([f, f, -1.0]) @ (R @ (X - C).T)
    uv = P[:2] / P[2]
    Rt = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    uv = Rt @ uv
    return np.stack([uv[0] + px, -uv[1] + py], -1)


@pytest.mark.parametrize("a,e,t", [(0.0, 0.0, 0.0), (0.7, 0.3, -0.2), (-2.7, -0.3, 1.2), (3.0, 1.2, 0.5)])
def test_projection_matches_pascal3d_formula(a, e, t):
    X = np.random.default_rng(0).uniform(-0.5, 0.5, (20, 3))
    cam = Camera.from_pose(a, e, t, 5.0, 240, 320, focal=3000.0, principal=[160.0, 120.0])
    pix, depth = cam.project(torch.tensor(X, dtype=torch.float64).float())
    ref = _nemo_project(X, a, e, t, 5.0, 3000.0, 160.0, 120.0)
    np.testing.assert_allclose(pix.numpy(), ref, rtol=0, atol=2e-3)
    assert bool((depth > 0).all())


def test_front_view_sees_the_front_and_z_is_up():
    cam = Camera.from_pose(0.0, 0.0, 0.0, 5.0, 100, 100)
    np.testing.assert_allclose(camera_center(0.0, 0.0, 5.0).numpy(), [0.0, -5.0, 0.0], atol=1e-6)
    pix, _ = cam.project(torch.tensor([[0.1, 0.0, 0.0], [0.0, 0.0, 0.1]]))
    assert pix[0, 0] > 50 and abs(pix[0, 1] - 50) < 1e-3  # +x to the right
    assert pix[1, 1] < 50 and abs(pix[1, 0] - 50) < 1e-3  # +z up (smaller row)


def test_angles_round_trip():
    rng = np.random.default_rng(1)
    a = torch.tensor(rng.uniform(-math.pi, math.pi, 100))
    e = torch.tensor(rng.uniform(-1.4, 1.4, 100))
    t = torch.tensor(rng.uniform(-math.pi, math.pi, 100))
    a2, e2, t2 = angles_from_rotation(pose_rotation(a, e, t))
    wrap = lambda x: torch.remainder(x + math.pi, 2 * math.pi) - math.pi  # noqa: E731
    assert float(wrap(a2 - a).abs().max()) < 1e-6
    assert float((e2 - e).abs().max()) < 1e-6
    assert float(wrap(t2 - t).abs().max()) < 1e-6


def test_rotation_error_known_answers():
    R = pose_rotation(torch.tensor(0.4), torch.tensor(0.2), torch.tensor(0.1)).double()
    assert float(rotation_error(R, R)) < 1e-6
    # A pure in-plane change of 30 degrees is a 30-degree rotation.
    R2 = pose_rotation(torch.tensor(0.4), torch.tensor(0.2), torch.tensor(0.1 + math.pi / 6)).double()
    assert abs(float(rotation_error(R, R2)) - math.pi / 6) < 1e-6
    # Against scipy's matrix logarithm: ||logm(R1^T R2)||_F / sqrt(2).
    from scipy.linalg import logm

    R3 = pose_rotation(torch.tensor(2.0), torch.tensor(-0.5), torch.tensor(1.0)).double()
    ref = np.linalg.norm(logm(R.numpy().T @ R3.numpy()), "fro") / math.sqrt(2)
    assert abs(float(rotation_error(R, R3)) - ref) < 1e-6


def test_ray_directions_hit_projected_points():
    cam = Camera.from_pose(0.5, 0.4, 0.3, 5.0, 60, 80, focal=300.0, principal=[37.0, 31.0])
    d = cam.ray_directions()  # [H, W, 3]
    X = cam.center() + 4.0 * d[20, 10]
    pix, _ = cam.project(X[None])
    np.testing.assert_allclose(pix[0].numpy(), [10.5, 20.5], atol=1e-3)


def test_scaled_camera_projects_to_scaled_pixels():
    cam = Camera.from_pose(0.5, 0.4, 0.3, 5.0, 240, 320, principal=[150.0, 130.0])
    X = torch.tensor([[0.2, -0.1, 0.3]])
    p_full, _ = cam.project(X)
    p_small, _ = cam.scaled(1 / 8).project(X)
    np.testing.assert_allclose((p_full / 8).numpy(), p_small.numpy(), atol=1e-4)


def test_batched_azimuth_with_scalar_pose_values():
    a = torch.linspace(-3.0, 3.0, 12)
    cam = Camera.from_pose(a, 0.3, 0.1, 5.0, 64, 80)
    assert cam.center().shape == (12, 3) and cam.rotation().shape == (12, 3, 3)
    pix, depth = cam.project(torch.zeros(12, 1, 3))
    assert pix.shape == (12, 1, 2)
    np.testing.assert_allclose(depth.numpy(), 5.0, rtol=1e-5)


def test_rotation_error_takes_mixed_precision():
    R32 = pose_rotation(torch.tensor(0.4), torch.tensor(0.2), torch.tensor(0.1))
    R64 = pose_rotation(torch.tensor(0.4), torch.tensor(0.2), torch.tensor(0.1 + math.pi / 6)).double()
    assert abs(float(rotation_error(R64, R32)) - math.pi / 6) < 1e-5
    assert abs(float(rotation_error(R32.numpy(), R64.numpy())) - math.pi / 6) < 1e-5

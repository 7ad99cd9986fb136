"""Exact point-triangle distance (ntdm.geometry.distance) against independent references."""
import numpy as np
import pytest
import torch
import trimesh

from ntdm.geometry.distance import (
    TriangleIndex,
    brute_force_nearest,
    nearest_faces,
    point_mesh_sqdist,
    point_triangle_sqdist,
)


def _segment_dist(p, a, b):
    t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    return np.linalg.norm(p - (a + t * (b - a)))


def reference_distance(p: np.ndarray, tri: np.ndarray) -> float:
    """Independent formula: plane distance when the projection is inside, else the nearest edge."""
    a, b, c = tri
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n)
    q = p - np.dot(p - a, n) * n
    inside = all(np.dot(np.cross(y - x, q - x), n) >= 0 for x, y in ((a, b), (b, c), (c, a)))
    if inside:
        return abs(float(np.dot(p - a, n)))
    return min(_segment_dist(p, a, b), _segment_dist(p, b, c), _segment_dist(p, c, a))


@pytest.fixture(autouse=True, scope="module")  # imported by the other test_geometry_* modules
def one_thread():
    # The machine's cores are shared; one thread avoids oversubscription in these small kernels.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


TRI = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.2, 0.8, 0.0]])


def _dist(p, tri=TRI):
    return float(point_triangle_sqdist(torch.tensor(p, dtype=torch.float64),
                                       torch.tensor(tri, dtype=torch.float64)).sqrt())


@pytest.mark.parametrize("h", [0.0, 0.3, -0.7])
def test_face_region_distance_is_the_height_above_the_plane(h):
    inside = TRI.mean(0)
    assert _dist(inside + [0, 0, h]) == pytest.approx(abs(h), abs=1e-12)


def test_edge_region_distance_is_the_distance_to_the_edge_line():
    a, b = TRI[0], TRI[1]
    mid = 0.5 * (a + b)  # edge AB lies on y = 0 and the triangle on y > 0
    p = mid + np.array([0.0, -0.4, 0.3])
    assert _dist(p) == pytest.approx(0.5, abs=1e-12)


@pytest.mark.parametrize("vertex,direction", [(0, [-1.0, -1.0, 0.5]), (1, [1.0, -0.2, -0.3]), (2, [0.0, 1.0, 0.2])])
def test_vertex_region_distance_is_the_distance_to_the_vertex(vertex, direction):
    p = TRI[vertex] + 0.25 * np.array(direction)
    assert _dist(p) == pytest.approx(np.linalg.norm(p - TRI[vertex]), abs=1e-12)


def test_random_points_and_triangles_match_the_numpy_reference():
    rng = np.random.default_rng(0)
    tris = rng.normal(size=(400, 3, 3))
    pts = rng.normal(size=(400, 3)) * 2
    got = point_triangle_sqdist(torch.tensor(pts), torch.tensor(tris)).sqrt().numpy()
    want = np.array([reference_distance(p, t) for p, t in zip(pts, tris)])
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


def test_gradient_matches_finite_differences_in_points_and_vertices():
    rng = np.random.default_rng(1)
    pts = torch.tensor(rng.normal(size=(20, 3)), requires_grad=True)
    tris = torch.tensor(rng.normal(size=(20, 3, 3)), requires_grad=True)
    # Region boundaries (where the gradient is discontinuous) have measure zero; random points avoid them.
    assert torch.autograd.gradcheck(point_triangle_sqdist, (pts, tris), eps=1e-6, atol=1e-6)


def _mixed_mesh():
    """Big flat panels plus a finely tessellated sphere: both KD-tree candidate kinds matter."""
    box = trimesh.creation.box((3.0, 0.2, 2.0))
    ball = trimesh.creation.icosphere(2, radius=0.4)
    ball.apply_translation((0.5, 0.6, 0.2))
    m = trimesh.util.concatenate([box, ball])
    return torch.tensor(m.vertices, dtype=torch.float32), torch.tensor(m.faces, dtype=torch.int64)


@pytest.mark.parametrize("spread", [0.05, 3.0])
def test_kd_tree_search_finds_the_exact_nearest_face(spread):
    verts, faces = _mixed_mesh()
    gen = torch.Generator().manual_seed(2)
    pts = verts[torch.randint(len(verts), (500,), generator=gen)] + spread * torch.randn(500, 3, generator=gen)
    tri = verts[faces]
    want, _ = brute_force_nearest(pts, tri)
    for n_large in (0, 8):
        idx = nearest_faces(pts, verts, faces, k=4, n_large=n_large)
        got = point_triangle_sqdist(pts, tri[idx])
        assert torch.equal(got, want)  # same float32 arithmetic on the same (or a tied) face


def test_brute_force_chunking_does_not_change_the_result():
    verts, faces = _mixed_mesh()
    pts = torch.randn(300, 3)
    d_big, i_big = brute_force_nearest(pts, verts[faces])
    d_small, i_small = brute_force_nearest(pts, verts[faces], max_pairs=20000)  # 60 chunks
    assert torch.equal(d_big, d_small) and torch.equal(i_big, i_small)


def test_point_mesh_distance_differentiates_the_mesh_vertices():
    verts, faces = _mixed_mesh()
    verts = verts.double().requires_grad_()
    pts = torch.tensor([[0.0, -2.0, 0.0]], dtype=torch.float64)  # 1.9 in front of the box's -y face
    d2, _ = point_mesh_sqdist(pts, verts, faces)
    assert float(d2.detach().sqrt()) == pytest.approx(1.9, abs=1e-6)  # the box is float32
    d2.sum().backward()
    # Moving the nearest face's vertices by t along -y shortens the distance by t: total dd2/dy = -2 d.
    assert float(verts.grad[:, 1].sum()) == pytest.approx(2 * float(d2.detach().sqrt()), abs=1e-9)


def test_index_rejects_bad_shapes_with_the_argument_name():
    verts, faces = _mixed_mesh()
    with pytest.raises(ValueError, match="faces"):
        TriangleIndex(verts, faces.int())
    with pytest.raises(ValueError, match="points"):
        TriangleIndex(verts, faces).nearest(torch.zeros(4, 2))

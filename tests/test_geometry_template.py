"""The sphere template, its polar uv across the seam, and the flipped/collapsed face checks."""
import math

import pytest
import torch
import trimesh
from test_geometry_distance import one_thread  # noqa: F401  (fixture)

from ntdm.geometry.quality import centroid_facing_faces, collapsed_faces, face_areas, flipped_faces, signed_volume
from ntdm.geometry.topology import MeshTopology
from ntdm.shading import polar_uv, sample_texture
from ntdm.template import icosphere


@pytest.fixture(scope="module")
def sphere():
    verts, faces = icosphere(4)
    return verts, faces, MeshTopology.from_faces(faces, verts.shape[0])


def test_template_is_the_papers_watertight_outward_sphere(sphere):
    verts, faces, _ = sphere
    assert verts.shape == (2562, 3) and faces.shape == (5120, 3)
    mesh = trimesh.Trimesh(verts.numpy(), faces.numpy(), process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    # Outward winding: positive enclosed volume, close to the unit ball's 4/3 pi (inscribed polyhedron).
    assert 0.98 * 4 / 3 * math.pi < float(signed_volume(verts, faces)) < 4 / 3 * math.pi


def test_texture_lookup_is_continuous_across_the_u_seam():
    # The seam is the -x half-plane (u = 0 = 1). Points at y = +-eps lie 2 eps apart on the sphere;
    # a texture lookup there must differ by O(eps * gradient), not jump across the whole texture.
    tex = torch.randn(1, 16, 16, 4)
    eps = 1e-4
    z = torch.linspace(-0.9, 0.9, 50)
    x = -torch.sqrt(1 - z * z)
    above = torch.stack([x, torch.full_like(x, eps), z], -1)
    below = torch.stack([x, torch.full_like(x, -eps), z], -1)
    uv_a, uv_b = polar_uv(above), polar_uv(below)
    assert bool((uv_a[:, 0] > 0.99).all() and (uv_b[:, 0] < 0.01).all())  # the uv really wraps here
    texel_jump = float((sample_texture(tex, uv_a) - sample_texture(tex, uv_b)).abs().max())
    max_slope = float(tex.abs().max()) * 2 * 16  # |d tex / du| <= 2 max|tex| per texel width 1/16
    assert texel_jump <= max_slope * (2 * eps / (2 * math.pi * 0.43)) + 1e-5  # radius >= 0.43 at |z| <= 0.9


def test_the_template_has_no_flipped_centroid_facing_or_collapsed_faces(sphere):
    verts, faces, topo = sphere
    assert not flipped_faces(verts, faces, topo).any()
    assert not centroid_facing_faces(verts, faces).any()
    assert not collapsed_faces(verts, faces).any()


def test_a_mirrored_template_is_flipped_everywhere(sphere):
    verts, faces, topo = sphere
    mirrored = verts * torch.tensor([-1.0, 1.0, 1.0])
    assert bool(flipped_faces(mirrored, faces, topo).all())


def test_folding_a_vertex_over_its_neighbour_flips_faces_there_and_nowhere_else(sphere):
    verts, faces, topo = sphere
    v = 100
    ring = faces[(faces == v).any(1)]
    u = int(ring[ring != v][0])  # one neighbour
    folded = verts.clone()
    # v moves to the far side of u: in the two faces (v, u, w) it crosses the line u-w, so these
    # two are wound backwards and fold over their neighbours across u-w.
    folded[v] = verts[u] + 1.5 * (verts[u] - verts[v])
    flips = flipped_faces(folded, faces, topo)
    inverted = (faces == v).any(1) & (faces == u).any(1)
    assert int(inverted.sum()) == 2 and bool(flips[inverted].all())
    near = torch.isin(faces, ring.flatten()).any(1)  # faces touching v's 1-ring
    assert not flips[~near].any()
    assert int(flips.sum()) < 20


def test_a_concave_but_valid_surface_faces_its_centroid_without_being_flipped(sphere):
    verts, faces, topo = sphere
    # A deep smooth dent on the +x side: a correct surface whose dent faces look at the centroid.
    dent = verts.clone()
    dent[:, 0] -= 1.4 * torch.exp(-((verts[:, 1] ** 2 + verts[:, 2] ** 2) / 0.15)) * (verts[:, 0] > 0)
    assert centroid_facing_faces(dent, faces).sum() > 20
    assert not flipped_faces(dent, faces, topo).any()


def test_collapsing_a_vertex_onto_its_neighbour_collapses_the_two_shared_faces(sphere):
    verts, faces, _ = sphere
    a, b = int(faces[0, 0]), int(faces[0, 1])
    squashed = verts.clone()
    squashed[a] = verts[b]
    shared = ((faces == a).any(1) & (faces == b).any(1))
    assert int(shared.sum()) == 2
    assert torch.equal(collapsed_faces(squashed, faces), shared)
    assert float(face_areas(squashed, faces)[shared].abs().max()) == 0.0


def test_topology_rejects_an_open_mesh():
    box = trimesh.creation.box()
    faces = torch.tensor(box.faces[:-1], dtype=torch.int64)
    with pytest.raises(ValueError, match="not closed"):
        MeshTopology.from_faces(faces, 8)


@pytest.mark.parametrize("level", range(6))
def test_the_template_is_trimeshs_icosphere_bit_for_bit(level):
    # Trained models' per-vertex outputs follow the template's vertex order, which earlier
    # releases took from trimesh: the own subdivision must give the same vertices, in that order.
    import numpy as np

    verts, faces = icosphere(level, dtype=torch.float64)
    ref = trimesh.creation.icosphere(subdivisions=level, radius=1.0)
    assert np.array_equal(verts.numpy(), np.asarray(ref.vertices))
    assert np.array_equal(faces.numpy(), np.asarray(ref.faces))


def test_building_the_template_imports_no_trimesh():
    # trimesh (and the scipy it imports) cost a fresh process half a second: decision 036.
    import subprocess
    import sys

    code = "import sys; from ntdm.template import icosphere; icosphere(3); print('trimesh' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"

"""DeformableMesh (the shape-model contract), its files, mesh I/O and the regularisers."""
import json

import pytest
import torch
import trimesh
from test_geometry_distance import one_thread  # noqa: F401  (fixture)

from ntdm.geometry import DeformableMesh, interpolate_latents, load_shape_models
from ntdm.geometry.regularizers import laplacian_smoothing, normal_consistency
from ntdm.geometry.topology import MeshTopology
from ntdm.io import find_cad_categories, load_mesh, save_mesh


def _trained_like(seed=0, k=3):
    torch.manual_seed(seed)
    model = DeformableMesh(k, "car", [f"{i + 1:02d}" for i in range(k)], level=2, hidden=16,
                           init_scale=(0.5, 0.2, 0.15))
    with torch.no_grad():  # a non-zero Psi so that z matters
        model.psi.head.weight.normal_(0, 0.1)
    return model


def test_untrained_model_is_the_template_scaled_per_axis():
    model = DeformableMesh(4, "car", level=2, init_scale=(0.5, 0.2, 0.15))
    verts = model(model.one_hot(2))
    assert torch.allclose(verts, model.template * torch.tensor([0.5, 0.2, 0.15]), atol=1e-6)


def test_forward_shapes_batching_and_instance_scale():
    model = _trained_like()
    z = torch.stack([model.one_hot(1), model.one_hot(3)])
    batched = model(z)
    assert batched.shape == (2, model.template.shape[0], 3)
    assert torch.allclose(batched[1], model(model.one_hot(3)), atol=1e-6)
    s_prime = torch.tensor([1.0, 2.0, 0.5])
    assert torch.allclose(model(z[0], s_prime), model(z[0]) * s_prime, atol=1e-6)
    assert model(z[0], s_prime.expand(2, 3)).shape == (2, model.template.shape[0], 3)
    with pytest.raises(ValueError, match="z: expected"):
        model(torch.zeros(5))


def test_latents_one_hot_is_one_based_and_the_average_is_uniform():
    model = _trained_like()
    assert torch.equal(model.one_hot(1), torch.tensor([1.0, 0.0, 0.0]))
    assert torch.allclose(model.average_latent(), torch.full((3,), 1 / 3))
    with pytest.raises(ValueError, match="cad_index"):
        model.one_hot(0)
    path = interpolate_latents(model.one_hot(1), model.one_hot(2), 5)
    assert torch.equal(path[0], model.one_hot(1)) and torch.equal(path[-1], model.one_hot(2))
    assert torch.allclose(path[2], torch.tensor([0.5, 0.5, 0.0]))


def test_gradients_reach_latent_scale_and_network():
    model = _trained_like()
    z = model.average_latent().requires_grad_()
    s_prime = torch.ones(3, requires_grad=True)
    model(z, s_prime).pow(2).sum().backward()
    assert z.grad.abs().sum() > 0 and s_prime.grad.abs().sum() > 0
    assert model.log_scale.grad.abs().sum() > 0


def test_save_load_round_trip_reproduces_the_shapes(tmp_path):
    model = _trained_like()
    model.save(tmp_path / "car")
    config = json.loads((tmp_path / "car" / "config.json").read_text())
    assert config["format_version"] == 2 and config["cad_names"] == ["01", "02", "03"]
    loaded = DeformableMesh.load(tmp_path / "car")
    assert loaded.category == "car" and loaded.latent_dim == 3 and loaded.cad_names == model.cad_names
    assert torch.equal(loaded.faces, model.faces)
    z = torch.tensor([0.2, 0.5, 0.3])
    assert torch.equal(loaded(z), model(z))
    models = load_shape_models(tmp_path)
    assert list(models) == ["car"]


def test_loading_another_format_version_fails_clearly(tmp_path):
    model = _trained_like()
    model.save(tmp_path)
    payload = torch.load(tmp_path / "model.pt", weights_only=True)
    payload["format_version"] = 99
    torch.save(payload, tmp_path / "model.pt")
    with pytest.raises(ValueError, match="format_version 99"):
        DeformableMesh.load(tmp_path)
    with pytest.raises(FileNotFoundError, match="model.pt"):
        DeformableMesh.load(tmp_path / "missing")


@pytest.mark.parametrize("suffix", [".off", ".obj", ".ply", ".stl"])
def test_mesh_files_round_trip(tmp_path, suffix):
    box = trimesh.creation.box((1.0, 0.5, 0.25))
    path = tmp_path / f"01{suffix}"
    save_mesh(path, box.vertices, box.faces)
    back = load_mesh(path)
    assert len(back.faces) == 12 and back.is_watertight
    assert back.volume == pytest.approx(0.125, rel=1e-6)


def test_mesh_reading_errors_name_the_file(tmp_path):
    with pytest.raises(ValueError, match="unsupported mesh format"):
        load_mesh(tmp_path / "a.gltf")
    with pytest.raises(FileNotFoundError, match="b.off"):
        load_mesh(tmp_path / "b.off")
    (tmp_path / "c.off").write_text("OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n")
    with pytest.raises(ValueError, match="c.off"):
        load_mesh(tmp_path / "c.off")


def test_cad_folder_layouts(tmp_path):
    box = trimesh.creation.box()
    for cat in ("car", "bus"):
        for i in (1, 2):
            save_mesh(tmp_path / "CAD" / cat / f"{i:02d}.off", box.vertices, box.faces)
    root = find_cad_categories(tmp_path / "CAD")
    assert list(root) == ["bus", "car"] and [p.name for p in root["car"]] == ["01.off", "02.off"]
    assert list(find_cad_categories(tmp_path / "CAD" / "car")) == ["car"]
    with pytest.raises(ValueError, match="no .off"):
        find_cad_categories(tmp_path)


def test_normal_consistency_of_a_cube_is_two_thirds():
    # 18 edges: 12 cube edges at 90 degrees (1 - cos = 1), 6 face diagonals flat (0).
    box = trimesh.creation.box()
    verts, faces = torch.tensor(box.vertices, dtype=torch.float32), torch.tensor(box.faces)
    topo = MeshTopology.from_faces(faces, 8)
    assert topo.edge_faces.shape == (18, 2)
    assert float(normal_consistency(verts, faces, topo)) == pytest.approx(2 / 3, abs=1e-6)


def test_laplacian_and_normal_consistency_of_an_octahedron():
    # Every vertex of the unit octahedron has 4 neighbours averaging to the origin: |L v| = |v| = 1.
    # Adjacent face normals make arccos(1/3) (the dihedral angle is arccos(-1/3)): 1 - cos = 2/3.
    verts = torch.tensor([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=torch.float32)
    faces = torch.tensor([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    mesh = trimesh.Trimesh(verts.numpy(), faces.numpy(), process=False)
    assert mesh.is_winding_consistent and mesh.volume > 0
    topo = MeshTopology.from_faces(faces, 6)
    assert float(laplacian_smoothing(verts, topo)) == pytest.approx(1.0, abs=1e-6)
    assert float(laplacian_smoothing(2 * verts, topo)) == pytest.approx(2.0, abs=1e-6)
    assert float(normal_consistency(verts, faces, topo)) == pytest.approx(2 / 3, abs=1e-6)

"""Fitting deformable meshes to known CAD meshes (ntdm.geometry.fitting) and the fit-shapes command.

The fit uses the demo setting (ShapeFitConfig.fast) on a level-3 template (642 vertices) for 120 steps:
thresholds are the issue's, Chamfer <= 1.5 % of each CAD mesh's bounding-box diagonal, and no
flipped faces. (Measured at these settings: box 0.13 %, cylinder 0.09 %, car 0.5 %.)
"""
import argparse
import json

import numpy as np
import pytest
import torch
import trimesh
from test_geometry_distance import one_thread  # noqa: F401  (fixture)

from ntdm.commands import fit_shapes as fit_shapes_command
from ntdm.geometry import DeformableMesh, ShapeFitConfig, fit_shapes, fitting, load_shape_models
from ntdm.geometry.quality import chamfer_distance
from ntdm.io import load_mesh, save_mesh

CHAMFER_MAX = 0.015


def car_like(length=1.0, width=0.42, height=0.3) -> trimesh.Trimesh:
    """A body, a cabin and four wheels united into one closed surface, centred, length along x."""
    body = trimesh.creation.box((length, width, 0.55 * height))
    body.apply_translation((0, 0, -0.1 * height))
    cabin = trimesh.creation.box((0.5 * length, 0.9 * width, 0.45 * height))
    cabin.apply_translation((-0.05 * length, 0, 0.3 * height))
    parts = [body, cabin]
    for x in (-0.32 * length, 0.32 * length):
        for y in (-0.425 * width, 0.425 * width):
            wheel = trimesh.creation.cylinder(radius=0.25 * height, height=0.2 * width, sections=24)
            wheel.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
            wheel.apply_translation((x, y, -0.3 * height))
            parts.append(wheel)
    mesh = trimesh.boolean.union(parts, engine="manifold")
    mesh.apply_translation(-mesh.bounding_box.centroid)
    return mesh


def known_meshes() -> dict[str, trimesh.Trimesh]:
    cylinder = trimesh.creation.cylinder(radius=0.25, height=1.0, sections=32)
    cylinder.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0)))
    return {"01": trimesh.creation.box((1.0, 0.5, 0.4)), "02": cylinder, "03": car_like()}


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    root = tmp_path_factory.mktemp("shapes")
    for name, mesh in known_meshes().items():
        save_mesh(root / "CAD" / "car" / f"{name}.off", mesh.vertices, mesh.faces)
    config = ShapeFitConfig.fast(steps=120, level=3, eval_samples=5000)
    report = fit_shapes(root / "CAD", root / "model", config, seed=0, progress=False)
    return root, config, report


def test_each_one_hot_latent_fits_its_mesh_without_flipped_faces(fitted):
    _, _, report = fitted
    rows = {m["name"]: m for m in report["meshes"]}
    assert sorted(rows) == ["01", "02", "03"]
    for row in rows.values():
        assert row["chamfer_rel"] <= CHAMFER_MAX, row
        assert row["flipped_faces"] == 0 and row["collapsed_faces"] == 0, row


def test_the_latent_selects_the_shape(fitted):
    root, _, _ = fitted
    model = load_shape_models(root / "model")["car"]
    cads = known_meshes()
    gen = torch.Generator().manual_seed(0)
    box = cads["01"]
    box_v, box_f = torch.tensor(box.vertices, dtype=torch.float32), torch.tensor(box.faces)
    with torch.no_grad():
        own = chamfer_distance(model(model.one_hot(1)), model.faces, box_v, box_f, 3000, gen)["chamfer"]
        other = chamfer_distance(model(model.one_hot(2)), model.faces, box_v, box_f, 3000, gen)["chamfer"]
    assert other > 5 * own


def test_outputs_follow_the_documented_layout(fitted):
    root, config, report = fitted
    out = root / "model"
    on_disk = json.loads((out / "report.json").read_text())
    assert set(on_disk) >= {"meshes", "time_s", "categories"}
    assert on_disk["meshes"][0]["category"] == "car" and on_disk["time_s"] > 0
    assert on_disk["categories"]["car"]["steps"] == config.steps
    model = DeformableMesh.load(out / "car")
    assert model.cad_names == ["01", "02", "03"] and model.template.shape == (642, 3)
    fitted_obj = load_mesh(out / "car" / "fitted" / "03.obj")
    with torch.no_grad():
        verts = model(model.one_hot(3)).numpy()
    assert np.allclose(np.sort(fitted_obj.vertices, axis=0), np.sort(verts, axis=0), atol=1e-5)
    assert not (out / "car" / fitting.CHECKPOINT_FILE).exists()


def test_a_finished_category_is_not_fitted_again(fitted, monkeypatch):
    root, config, report = fitted
    monkeypatch.setattr(fitting, "fit_shape_model", lambda *a, **k: pytest.fail("refitted a finished category"))
    again = fit_shapes(root / "CAD", root / "model", config, seed=0, progress=False)
    assert again["meshes"] == report["meshes"]


def test_an_interrupted_fit_resumes_to_the_same_model(tmp_path, monkeypatch):
    meshes = [trimesh.creation.box((1.0, 0.6, 0.4)), trimesh.creation.icosphere(2, radius=0.5)]
    config = ShapeFitConfig.fast(steps=8, level=1, checkpoint_every=4, refresh_every=2, eval_samples=500)
    straight, _ = fitting.fit_shape_model(meshes, ["a", "b"], "x", config, seed=3, progress=False)

    save = fitting._save_checkpoint

    def save_then_die(*args):
        save(*args)
        raise KeyboardInterrupt  # killed right after the step-4 checkpoint

    ckpt = tmp_path / "checkpoint.pt"
    monkeypatch.setattr(fitting, "_save_checkpoint", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        fitting.fit_shape_model(meshes, ["a", "b"], "x", config, seed=3, checkpoint=ckpt, progress=False)
    monkeypatch.setattr(fitting, "_save_checkpoint", save)
    loss, steps_run = fitting.fitting_loss, []
    monkeypatch.setattr(fitting, "fitting_loss", lambda *a: steps_run.append(1) or loss(*a))
    resumed, _ = fitting.fit_shape_model(meshes, ["a", "b"], "x", config, seed=3, checkpoint=ckpt, progress=False)
    assert len(steps_run) == 4  # steps 5..8 only: it resumed rather than restarted
    z = torch.eye(2)
    with torch.no_grad():
        assert torch.allclose(resumed(z), straight(z), atol=1e-6)


def test_command_fits_a_single_category_folder(tmp_path, capsys):
    box = trimesh.creation.box((1.0, 0.5, 0.4))
    save_mesh(tmp_path / "bus" / "01.off", box.vertices, box.faces)
    parser = argparse.ArgumentParser(prog="ntdm")
    fit_shapes_command.register(parser.add_subparsers())
    args = parser.parse_args(["fit-shapes", str(tmp_path / "bus"), "--out", str(tmp_path / "m"), "--seed", "1",
                              "--fast", "--steps", "5", "--level", "1", "--eval-samples", "500", "--quiet"])
    assert args.func(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["meshes"][0]["category"] == "bus" and printed["meshes"][0]["name"] == "01"
    assert (tmp_path / "m" / "bus" / "model.pt").is_file() and (tmp_path / "m" / "report.json").is_file()
    config = json.loads((tmp_path / "m" / "bus" / "config.json").read_text())
    assert config["level"] == 1 and config["hidden"] == ShapeFitConfig.fast().hidden


def test_bad_settings_are_refused_by_name():
    with pytest.raises(ValueError, match="ShapeFitConfig.steps"):
        ShapeFitConfig(steps=0)
    with pytest.raises(ValueError, match="ShapeFitConfig.w_normal"):
        ShapeFitConfig(w_normal=-1.0)


def test_many_cad_models_at_once_all_get_fitted(one_thread):  # noqa: F811
    """Sixteen cars of eight subtypes fitted together for 100 steps: the median Chamfer distance
    falls below 2 % of the bounding-box diagonal (measured 1.2 %). With a plain softplus the last
    hidden layer of Psi died within 20 steps of such a fit, every latent then gave one ellipsoid,
    and the median stayed at 2.9 %."""
    from ntdm.data.cad import SUBTYPES, build_instance

    meshes = []
    for s in SUBTYPES["car"][:8]:
        for i in range(2):
            m, _ = build_instance("car", s.name, i, 0)
            meshes.append(trimesh.Trimesh(m.vertices, m.faces))
    names = [f"{k:02d}" for k in range(1, len(meshes) + 1)]
    _, report = fitting.fit_shape_model(meshes, names, "car", ShapeFitConfig.fast(steps=100, level=3, n_points=256,
                                                                                 eval_samples=500),
                                        seed=0, progress=False)
    assert float(np.median([m["chamfer_rel"] for m in report["meshes"]])) < 0.02

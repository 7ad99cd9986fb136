"""Held-out CAD instances and subtypes never reach shape fitting or training; inference starts
from one latent per training subtype."""
import json

import pytest
import torch

from ntdm.data.cad import ROLE_HELDOUT_INSTANCE, ROLE_HELDOUT_SUBTYPE, ROLE_TRAIN, SUBTYPES, CadLayout
from ntdm.data.generate import Settings, generate
from ntdm.geometry import DeformableMesh, ShapeFitConfig, fit_shapes
from ntdm.inference.config import InferenceConfig
from ntdm.inference.init_grid import initial_latents, search_latents

LAYOUT = dict(instances=2, heldout_instances=1, heldout_subtypes=1, train_subtypes=2)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    out = tmp_path_factory.mktemp("heldout")
    generate(out, Settings(categories=("car",), per_category=3, levels=("L0",), val_per_level=1,
                           nuisances=("shape", "subtype"), val_per_nuisance=2, height=48, width=64, focal=210.0,
                           spp=1, seed=3, **LAYOUT), workers=1, progress=False)
    return out


def test_layout_orders_training_then_heldout_instances_then_heldout_subtypes():
    entries = CadLayout(**LAYOUT).entries("car")
    names = [s.name for s in SUBTYPES["car"]]
    assert [(e.cad_index, e.subtype, e.instance, e.role) for e in entries] == [
        (1, names[0], 0, ROLE_TRAIN), (2, names[0], 1, ROLE_TRAIN),
        (3, names[1], 0, ROLE_TRAIN), (4, names[1], 1, ROLE_TRAIN),
        (5, names[0], 2, ROLE_HELDOUT_INSTANCE), (6, names[1], 2, ROLE_HELDOUT_INSTANCE),
        (7, names[-1], 0, ROLE_HELDOUT_SUBTYPE), (8, names[-1], 1, ROLE_HELDOUT_SUBTYPE)]


def test_the_subtypes_file_names_every_cad_index(data):
    record = json.loads((data / "CAD" / "car" / "subtypes.json").read_text())
    assert [m["cad_index"] for m in record["models"]] == list(range(1, 9))
    assert sorted(p.name for p in (data / "CAD" / "car").glob("*.off")) == [f"{i:02d}.off" for i in range(1, 9)]


def test_shape_fitting_sees_only_the_training_instances(data, tmp_path):
    fit_shapes(data / "CAD", tmp_path, ShapeFitConfig.fast(steps=2, level=2, n_points=64, eval_samples=64), progress=False)
    model = DeformableMesh.load(tmp_path / "car")
    names = [s.name for s in SUBTYPES["car"]]
    assert model.cad_names == ["01", "02", "03", "04"] and model.latent_dim == 4
    assert model.subtypes == [(names[0], [1, 2]), (names[1], [3, 4])]
    report = json.loads((tmp_path / "car" / "report.json").read_text())
    assert [m["name"] for m in report["meshes"]] == ["01", "02", "03", "04"]
    assert sorted(p.stem for p in (tmp_path / "car" / "fitted").glob("*.obj")) == ["01", "02", "03", "04"]


def test_training_images_use_only_training_instances(data):
    from ntdm.data import Pascal3DDataset

    train = Pascal3DDataset(data, "train")
    assert {train[i]["cad_index"] for i in range(len(train))} <= {1, 2, 3, 4}
    shape = Pascal3DDataset(data, "val", subset="shape")
    subtype = Pascal3DDataset(data, "val", subset="subtype")
    assert {shape[i]["cad_index"] for i in range(len(shape))} <= {5, 6}
    assert {subtype[i]["cad_index"] for i in range(len(subtype))} <= {7, 8}


def test_onehot_start_latents_are_one_per_subtype():
    model = DeformableMesh(3, "car", ["01", "02", "03"], level=1, hidden=8, layers=1,
                           subtypes=[("sedan", [1, 2]), ("suv", [3])])
    z = initial_latents(model, "onehot")
    assert torch.equal(z, torch.tensor([[0.5, 0.5, 0.0], [0.0, 0.0, 1.0]]))
    random = search_latents(model, InferenceConfig(latent_init="random"))
    assert random.shape == (2, 3) and torch.allclose(random.sum(-1), torch.ones(2))


def test_a_model_without_subtypes_starts_from_every_cad_model(tmp_path):
    model = DeformableMesh(3, "car", level=1, hidden=8, layers=1)
    assert torch.equal(initial_latents(model, "onehot"), torch.eye(3))
    model.save(tmp_path)
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["subtypes"] == [{"name": "01", "latents": [1]}, {"name": "02", "latents": [2]},
                                  {"name": "03", "latents": [3]}]


def test_subtypes_must_cover_every_latent_once():
    with pytest.raises(ValueError, match="subtypes: expected every latent index 1..3"):
        DeformableMesh(3, "car", level=1, hidden=8, layers=1, subtypes=[("a", [1, 2]), ("b", [2])])

"""Loaders of NeMo-layout data (ntdm.data): fixtures written in the real formats, bad input, CAD files."""
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from ntdm.data import AnnotationError, Pascal3DDataset, build_cad_model, collate, load_cad_models, write_annotation
from ntdm.data.cad import CATEGORIES, write_off
from ntdm.io import load_mesh

H, W = 48, 64
POSE = dict(azimuth=2.1, elevation=0.35, theta=-0.07, cad_index=3)


def _image(path: Path, seed: int = 0) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    rgb = np.random.default_rng(seed).integers(0, 256, (H, W, 3), dtype=np.uint8)
    Image.fromarray(rgb).save(path, quality=95)


def _list(root: Path, split: str, folder: str, names, fname="mesh03.txt") -> None:
    d = root / split / "lists" / folder
    d.mkdir(parents=True, exist_ok=True)
    (d / fname).write_text("\n".join(names))


def write_wufeim_sample(root: Path, folder: str, name: str, px: float, py: float, **extra) -> None:
    """A sample as wufeim/NeMo's data_preparation.py saves it (crop flavour, original-image record)."""
    _image(root / "val" / "images" / folder / f"{name}.JPEG")
    d = root / "val" / "annotations" / folder
    d.mkdir(parents=True, exist_ok=True)
    fields = dict(name=name, box=np.array([10.0, 58.0, 20.0, 84.0, 300.0, 500.0]),
                  box_ori=np.array([40.0, 200.0, 60.0, 260.0, 300.0, 500.0]),
                  box_obj=np.array([5.0, 40.0, 8.0, 50.0, H, W]), occ_mask=None, amodal_mask=None, inmodal_mask=None,
                  px=px, py=py, distance=5.0, azimuth=POSE["azimuth"], elevation=POSE["elevation"], theta=POSE["theta"],
                  focal=1.0, principal=np.array([250.0, 150.0]), viewport=3000.0, cad_index=POSE["cad_index"],
                  bbox=np.array([60.0, 40.0, 260.0, 200.0]), height=300, width=500, resize_rate=0.8,
                  padding_params=np.zeros(6, np.int64))
    fields.update(extra)
    np.savez(d / name, **fields)


def write_angtian_sample(root: Path, folder: str, name: str, principal, distance, box) -> None:
    """A sample as Angtian/NeMo's CreatePascal3DNeMo.py saves it: the original PASCAL3D+ record + crop box."""
    _image(root / "val" / "images" / folder / f"{name}.JPEG")
    d = root / "val" / "annotations" / folder
    d.mkdir(parents=True, exist_ok=True)
    np.savez(d / name, azimuth=POSE["azimuth"], elevation=POSE["elevation"], theta=POSE["theta"], distance=distance,
             focal=1.0, principal=np.array(principal, float), viewport=3000.0, cad_index=POSE["cad_index"],
             height=400, width=600, bbox=np.array([60.0, 40.0, 260.0, 200.0]), box=np.array(box, float))


def test_wufeim_crop_flavour_gives_the_crop_camera(tmp_path):
    write_wufeim_sample(tmp_path, "car", "n0001_00", px=32.0, py=24.0)
    _list(tmp_path, "val", "car", ["n0001_00"])
    item = Pascal3DDataset(tmp_path, "val", ["car"])[0]
    assert item["image"].shape == (3, H, W) and item["image"].dtype == torch.float32
    assert 0.0 <= float(item["image"].min()) and float(item["image"].max()) <= 1.0
    assert item["principal"].tolist() == [32.0, 24.0]
    assert item["focal"] == 3000.0 and item["distance"] == 5.0 and item["cad_index"] == 3
    assert item["azimuth"] == pytest.approx(POSE["azimuth"]) and item["theta"] == pytest.approx(POSE["theta"])
    assert item["amodal_mask"] is None and item["occluder_mask"] is None
    cam = item["camera"]
    assert cam.batch_shape == torch.Size([]) and (cam.height, cam.width, cam.focal) == (H, W, 3000.0)
    assert item["name"] == "car/n0001_00" and item["subset"] == "L0" and item["category"] == "car"


def test_angtian_original_flavour_rescales_the_principal_point_into_the_crop(tmp_path):
    # object at distance 12.5 -> the image is resized by 12.5 / 5 = 2.5, the crop starts at (x0, y0) = (300, 200)
    write_angtian_sample(tmp_path, "car", "a", principal=[130.0, 90.0], distance=12.5, box=[200, 248, 300, 364, 1000, 1500])
    _list(tmp_path, "val", "car", ["a.JPEG"])  # list lines may carry the extension
    item = Pascal3DDataset(tmp_path, "val", "car")[0]
    np.testing.assert_allclose(item["principal"].numpy(), [130 * 2.5 - 300, 90 * 2.5 - 200])
    assert item["distance"] == 5.0 and item["focal"] == 3000.0


def test_both_flavours_and_our_writer_give_the_same_item(tmp_path):
    write_wufeim_sample(tmp_path, "car", "w", px=25.0, py=22.5)
    write_angtian_sample(tmp_path, "car", "a", principal=[45.0, 42.5], distance=10.0, box=[62.5, 110.5, 65.0, 129.0, 800, 1200])
    _image(tmp_path / "val" / "images" / "car" / "g.JPEG")
    write_annotation(tmp_path / "val" / "annotations" / "car" / "g.npz", name="g", category="car", focal_px=3000.0,
                     principal=(25.0, 22.5), image_size=(H, W), amodal_mask=np.zeros((H, W), bool),
                     **{k: POSE[k] for k in ("azimuth", "elevation", "theta", "cad_index")})
    _list(tmp_path, "val", "car", ["w", "a", "g"])
    ds = Pascal3DDataset(tmp_path, "val", ["car"])
    items = {it["name"]: it for it in (ds[i] for i in range(len(ds)))}
    X = torch.tensor([[0.3, -0.2, 0.1], [-0.4, 0.25, -0.05]])
    ref = items["car/w"]["camera"].project(X)[0]
    for name in ("car/a", "car/g"):
        for key in ("azimuth", "elevation", "theta", "distance", "focal", "cad_index"):
            assert items[name][key] == pytest.approx(items["car/w"][key]), (name, key)
        torch.testing.assert_close(items[name]["camera"].project(X)[0], ref, rtol=0, atol=1e-4)


def test_occluded_levels_read_the_fgl_folders_and_occluder_masks(tmp_path):
    occ = np.zeros((H, W), np.uint8)
    occ[10:30, 5:40] = 1
    write_wufeim_sample(tmp_path, "busFGL2_BGL2", "x", px=32.0, py=24.0, occ_mask=occ)
    _list(tmp_path, "val", "busFGL2_BGL2", ["x"], "mesh01.txt")
    item = Pascal3DDataset(tmp_path, "val", ["bus"], subset="L2")[0]
    assert item["occluder_mask"].dtype == torch.bool and int(item["occluder_mask"].sum()) == 20 * 35
    assert item["name"] == "busFGL2_BGL2/x" and item["subset"] == "L2"


def test_oodcv_nuisances_from_the_annotation_field_or_a_list_file(tmp_path):
    for name, nuisance in (("p", "pose"), ("w", "weather"), ("i", "iid")):
        write_wufeim_sample(tmp_path, "car", name, px=32.0, py=24.0, nuisance=nuisance)
    _list(tmp_path, "val", "car", ["p", "w", "i"])
    assert [it[2] for it in Pascal3DDataset(tmp_path, "val", ["car"], subset="weather").items] == ["w"]
    (tmp_path / "val" / "lists" / "car_weather.txt").write_text("w\ni\n")  # an explicit list wins
    assert [it[2] for it in Pascal3DDataset(tmp_path, "val", ["car"], subset="weather").items] == ["w", "i"]


def test_collate_batches_cameras_that_project_like_the_single_ones(tmp_path):
    for k, (px, py) in enumerate([(32.0, 24.0), (30.0, 20.0), (35.0, 26.0)]):
        write_wufeim_sample(tmp_path, "car", f"s{k}", px=px, py=py, azimuth=0.5 * k)
    _list(tmp_path, "val", "car", ["s0", "s1", "s2"])
    ds = Pascal3DDataset(tmp_path, "val", ["car"])
    batch = collate([ds[i] for i in range(3)])
    assert batch["image"].shape == (3, 3, H, W) and batch["principal"].shape == (3, 2)
    assert batch["camera"].batch_shape == torch.Size([3]) and batch["amodal_mask"] is None
    X = torch.tensor([[0.2, 0.1, -0.3]])
    for i in range(3):
        torch.testing.assert_close(batch["camera"].index(i).project(X)[0], ds[i]["camera"].project(X)[0])


# ---- Bad input ----

def _one_sample(tmp_path, **extra):
    write_wufeim_sample(tmp_path, "car", "s", **{"px": 32.0, "py": 24.0, **extra})
    _list(tmp_path, "val", "car", ["s"])
    return Pascal3DDataset(tmp_path, "val", ["car"])


def test_missing_image_names_the_file(tmp_path):
    ds = _one_sample(tmp_path)
    (tmp_path / "val" / "images" / "car" / "s.JPEG").unlink()
    with pytest.raises(FileNotFoundError, match=r"images/car/s\.JPEG"):
        ds[0]


def test_truncated_image_names_the_file(tmp_path):
    ds = _one_sample(tmp_path)
    path = tmp_path / "val" / "images" / "car" / "s.JPEG"
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(ValueError, match=r"s\.JPEG.*truncated"):
        ds[0]


def test_annotation_missing_a_field_names_file_and_field(tmp_path):
    ds = _one_sample(tmp_path)
    path = tmp_path / "val" / "annotations" / "car" / "s.npz"
    fields = dict(np.load(path, allow_pickle=True))
    del fields["azimuth"]
    np.savez(path, **fields)
    with pytest.raises(AnnotationError, match=r"s\.npz.*'azimuth'"):
        ds[0]


@pytest.mark.parametrize("field,value,expected", [("elevation", "high", "a number"), ("cad_index", 2.5, "an integer"),
                                                  ("px", np.array([1.0, 2.0]), "a number")])
def test_annotation_field_of_the_wrong_type_names_file_and_field(tmp_path, field, value, expected):
    ds = _one_sample(tmp_path, **{field: value})
    with pytest.raises(AnnotationError, match=rf"s\.npz: field '{field}': expected {expected}"):
        ds[0]


def test_truncated_annotation_names_the_file(tmp_path):
    ds = _one_sample(tmp_path)
    path = tmp_path / "val" / "annotations" / "car" / "s.npz"
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(AnnotationError, match=r"s\.npz: not a readable \.npz"):
        ds[0]


def test_mask_of_the_wrong_shape_is_refused(tmp_path):
    ds = _one_sample(tmp_path, amodal_mask=np.ones((H + 1, W), bool))
    with pytest.raises(AnnotationError, match=r"'amodal_mask'.*shape"):
        ds[0]


def test_missing_list_folder_names_the_folder(tmp_path):
    _one_sample(tmp_path)
    with pytest.raises(FileNotFoundError, match=r"lists/carFGL1_BGL1"):
        Pascal3DDataset(tmp_path, "val", ["car"], subset="L1")


# ---- CAD models ----

def test_off_round_trip_and_load_cad_models(tmp_path):
    meshes = [build_cad_model("chair", i, seed=3).mesh for i in (1, 2)]
    for i, m in enumerate(meshes, 1):
        write_off(m, tmp_path / "CAD" / "chair" / f"{i:02d}.off")
    models = load_cad_models(tmp_path)
    assert list(models) == ["chair"] and len(models["chair"]) == 2
    for m, r in zip(meshes, models["chair"]):
        np.testing.assert_allclose(r.vertices, m.vertices, atol=1e-6)
        np.testing.assert_array_equal(r.faces, m.faces)


def test_off_reader_accepts_pascal3d_header_and_polygons(tmp_path):
    path = tmp_path / "q.off"
    path.write_text("OFF 4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")  # counts on the OFF line, a quad
    m = load_mesh(path)
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3]]


def test_cad_indices_with_a_gap_are_refused(tmp_path):
    m = build_cad_model("car", 1, 0).mesh
    write_off(m, tmp_path / "CAD" / "car" / "01.off")
    write_off(m, tmp_path / "CAD" / "car" / "03.off")
    with pytest.raises(ValueError, match="01..02"):
        load_cad_models(tmp_path)


@pytest.mark.parametrize("category", CATEGORIES)
def test_procedural_cad_models_are_watertight_normalised_and_vary(category):
    a, b = build_cad_model(category, 1, 0).mesh, build_cad_model(category, 2, 0).mesh
    for m in (a, b):
        assert m.is_watertight
        assert max(m.extents) == pytest.approx(1.0, abs=1e-6)
        np.testing.assert_allclose(m.bounds.mean(0), 0.0, atol=1e-6)
        assert m.bounds[0, 2] == pytest.approx(-m.extents[2] / 2)
    assert not np.allclose(a.extents, b.extents, atol=1e-3)
    np.testing.assert_array_equal(build_cad_model(category, 1, 0).mesh.vertices, a.vertices)

"""Issue 17: every input of the list gets a ValueError naming the argument (or the file and the
field), what was expected and what came. One test (or parameter) per row of docs/robustness.md."""
from types import SimpleNamespace

import pytest
import torch
from _backends import INPUT_H, INPUT_W, available_backends, good_inputs

from ntdm.camera import Camera
from ntdm.renderer import make_renderer

H, W = INPUT_H, INPUT_W


BACKENDS = available_backends()


@pytest.fixture(scope="module")
def good():
    return good_inputs()


def _render(r, a, **change):
    a = {**a, **change}
    return r.render(a["verts"], a["faces"], a["template"], a["texture"], a["camera"], a.get("bg"))


def _similarity(r, a, **change):
    a = {**a, **change}
    return r.similarity(a["verts"], a["faces"], a["template"], a["texture"], a["camera"], a["feature_map"],
                        a["background"])


# ---- Camera ----

@pytest.mark.parametrize("field", ["azimuth", "elevation", "theta", "distance"])
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_camera_with_a_nan_or_inf_angle_or_distance(field, value):
    pose = dict(azimuth=0.2, elevation=0.1, theta=0.0, distance=5.0)
    pose[field] = value
    with pytest.raises(ValueError, match=rf"^camera\.{field}: expected finite values, got"):
        Camera.from_pose(**pose, height=H, width=W, focal=100.0)


@pytest.mark.parametrize("focal", [-100.0, 0.0, float("nan"), float("inf")])
def test_camera_with_a_non_positive_or_non_finite_focal(focal):
    with pytest.raises(ValueError, match=r"^camera\.focal: expected a positive finite number of pixels, got"):
        Camera.from_pose(0.2, 0.1, 0.0, 5.0, H, W, focal=focal)


def test_camera_with_a_nan_principal_point_or_a_bad_shape():
    with pytest.raises(ValueError, match=r"^camera\.principal: expected finite values, got \[nan, 6\.0\]"):
        Camera.from_pose(0.2, 0.1, 0.0, 5.0, H, W, focal=100.0, principal=[float("nan"), 6.0])
    with pytest.raises(ValueError, match=r"^camera\.principal: expected shape \[2\] or \[B, 2\]"):
        Camera.from_pose(0.2, 0.1, 0.0, 5.0, H, W, focal=100.0, principal=[1.0, 2.0, 3.0])


def test_camera_with_a_non_positive_distance_size_or_non_tensor_field():
    with pytest.raises(ValueError, match=r"^camera\.distance: expected positive values, got -1\.0"):
        Camera.from_pose(0.2, 0.1, 0.0, -1.0, H, W)
    with pytest.raises(ValueError, match=r"^camera\.height: expected a positive int \(pixels\), got 0"):
        Camera.from_pose(0.2, 0.1, 0.0, 5.0, 0, W)
    with pytest.raises(ValueError, match=r"^camera\.azimuth: expected a torch\.Tensor, got float"):
        Camera(0.2, torch.tensor(0.1), torch.tensor(0.0), torch.tensor(5.0), torch.tensor([8.0, 6.0]), H, W)


def test_camera_checks_keep_autograd_and_batches():
    a = torch.zeros(4, requires_grad=True)
    d = torch.full((4,), 5.0, requires_grad=True)
    cam = Camera(a, a * 0 + 0.1, a * 0, d, torch.tensor([8.0, 6.0]), H, W, 100.0)
    cam.project(torch.ones(1, 3))[0].sum().backward()
    assert a.grad is not None and d.grad is not None and bool(torch.isfinite(d.grad).all())
    with pytest.raises(ValueError, match=r"^camera\.elevation: expected finite values"):
        Camera(a, torch.tensor([0.0, float("nan"), 0.0, 0.0]), a * 0, d, torch.tensor([8.0, 6.0]), H, W, 100.0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_camera_inside_the_object_is_refused_as_camera_distance(backend, good):
    r = make_renderer(backend, H, W)
    inside = Camera.from_pose(0.2, 0.1, 0.0, 0.1, H, W, focal=100.0)  # the mesh's radius is 0.3
    for call in (lambda: _render(r, good, camera=inside), lambda: _similarity(r, good, camera=inside),
                 lambda: r.gbuffer(good["verts"], good["faces"], good["template"], inside)):
        with pytest.raises(ValueError, match=r"^camera\.distance: expected a camera centre outside the object.*"
                                             r"got distance 0\.1"):
            call()
    # A batch with one camera inside: refused too; just outside the bounding box: renders.
    cams = Camera.from_pose(torch.tensor([0.2, 0.2]), 0.0, 0.0, torch.tensor([5.0, 0.2]), H, W, focal=100.0)
    with pytest.raises(ValueError, match=r"^camera\.distance"):
        r.gbuffer(good["verts"], good["faces"], good["template"], cams)
    r.gbuffer(good["verts"], good["faces"], good["template"], Camera.from_pose(0.0, 0.0, 0.0, 0.31, H, W, focal=10.0))


# ---- Feature map and background ----

@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_nan_or_inf_feature_map_or_background(backend, value, good):
    r = make_renderer(backend, H, W)
    fmap = good["feature_map"].clone()
    fmap[1, 2, 3] = value
    with pytest.raises(ValueError, match=r"^feature_map: expected finite values, got 1 NaN or inf value\(s\)"):
        _similarity(r, good, feature_map=fmap)
    bg = good["background"].clone()
    bg[0] = value
    with pytest.raises(ValueError, match=r"^background: expected finite values"):
        _similarity(r, good, background=bg)
    with pytest.raises(ValueError, match=r"^background: expected finite floating-point values"):
        _render(r, good, bg=bg)


@pytest.mark.parametrize("backend", BACKENDS)
def test_feature_map_checked_once_is_checked_again_after_an_in_place_change(backend, good):
    """The value scan of a feature map is remembered per tensor version (CheckOnce): a feature map
    that passed and is then edited in place, or a background edited in place, is scanned again."""
    r = make_renderer(backend, H, W)
    fmap, bg = good["feature_map"].clone(), good["background"].clone()
    _similarity(r, good, feature_map=fmap, background=bg)
    _similarity(r, good, feature_map=fmap, background=bg)  # remembered: no rescan needed
    fmap[0, 1, 1] = float("nan")
    with pytest.raises(ValueError, match=r"^feature_map: expected finite values"):
        _similarity(r, good, feature_map=fmap, background=bg)
    fmap[0, 1, 1] = 0.0
    _similarity(r, good, feature_map=fmap, background=bg)
    bg[0] = float("inf")
    with pytest.raises(ValueError, match=r"^background: expected finite values"):
        _similarity(r, good, feature_map=fmap, background=bg)


# ---- Degenerate and open meshes ----

@pytest.mark.parametrize("backend", BACKENDS)
def test_face_with_a_repeated_index(backend, good):
    faces = good["faces"].clone()
    faces[3] = torch.tensor([5, 5, 7])
    with pytest.raises(ValueError, match=r"^faces: expected three distinct vertex indices per face, "
                                         r"got 1 face\(s\) with a repeated index, e\.g\. face 3 = \[5, 5, 7\]"):
        _render(make_renderer(backend, H, W), good, faces=faces)


@pytest.mark.parametrize("backend", BACKENDS)
def test_zero_area_face(backend, good):
    f = good["faces"]
    verts = good["verts"].clone()
    verts[f[0, 2]] = verts[f[0, 0]]  # two corners of face 0 at the same point
    with pytest.raises(ValueError, match=r"^faces: expected faces of non-zero area .*zero-area face"):
        _render(make_renderer(backend, H, W), good, verts=verts)


@pytest.mark.parametrize("backend", BACKENDS)
def test_open_mesh(backend, good):
    with pytest.raises(ValueError, match=r"^faces: expected a closed mesh \(every edge shared by two faces\), "
                                         r"got 3 boundary edge\(s\)"):
        _render(make_renderer(backend, H, W), good, faces=good["faces"][:-1])


def test_open_mesh_renders_when_asked_and_topology_is_rechecked_after_an_in_place_change(good):
    r = make_renderer("raster", H, W)
    faces = good["faces"].clone()
    _render(r, good, faces=faces)  # valid: cached
    faces[0, 1] = faces[0, 0]
    with pytest.raises(ValueError, match="^faces: expected three distinct"):
        _render(r, good, faces=faces)
    out = _render(make_renderer("raster", H, W, closed=False), good, faces=good["faces"][:-1])
    assert bool(torch.isfinite(out.features).all())


# ---- Texture ----

@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("shape", [(0, 4, 4, 3), (7, 0, 0, 3)])
def test_texture_without_bins_or_texels(backend, shape, good):
    with pytest.raises(ValueError, match=r"^texture: expected shape \[b, q, q, C\] with b >= 1 view bins and "
                                         r"q >= 1 texels per side, got \(" + ", ".join(map(str, shape))):
        _render(make_renderer(backend, H, W), good, texture=torch.zeros(shape))


# ---- infer_image ----

def _infer(image, camera):
    from ntdm.inference.config import InferenceConfig
    from ntdm.inference.models import Renderers
    from ntdm.inference.pipeline import infer_image

    trained = SimpleNamespace(stride=8, categories=[], textures={})
    return infer_image(image, camera, trained, {}, Renderers("raster"), InferenceConfig())


def test_infer_image_compares_the_cameras_size_with_the_images():
    cam = Camera.from_pose(0.0, 0.0, 0.0, 5.0, 64, 80, focal=300.0)
    with pytest.raises(ValueError, match=r"^camera: expected the image's size \(48, 80\) \(height, width\), "
                                         r"got \(64, 80\)"):
        _infer(torch.rand(3, 48, 80), cam)
    with pytest.raises(ValueError, match=r"^camera: expected an ntdm\.camera\.Camera, got dict"):
        _infer(torch.rand(3, 64, 80), {})


def test_infer_image_refuses_0_255_floats_and_nan_or_inf_pixels():
    cam = Camera.from_pose(0.0, 0.0, 0.0, 5.0, 64, 80, focal=300.0)
    levels = torch.arange(3 * 64 * 80).reshape(3, 64, 80) % 256  # every 8-bit level, as floats
    with pytest.raises(ValueError, match=r"^image: expected pixel values in \[0, 1\], got range \[0, 255\] "
                                         r"\(0-255 values\? divide by 255\)$"):
        _infer(levels.float(), cam)
    img = torch.rand(3, 64, 80)
    img[0, 5, 5] = float("nan")
    with pytest.raises(ValueError, match=r"^image: expected finite pixel values in \[0, 1\], got 1 NaN or inf"):
        _infer(img, cam)
    img = torch.full((3, 64, 80), 0.5)
    img[1, 2, 3] = -0.5
    with pytest.raises(ValueError, match=r"^image: expected pixel values in \[0, 1\], got range \[-0\.5, 0\.5\]$"):
        _infer(img, cam)


# ---- Checkpoints ----

@pytest.fixture(scope="module")
def trained_dir(tmp_path_factory):
    from ntdm.features import make_backbone
    from ntdm.training.artifacts import save_trained

    d = tmp_path_factory.mktemp("run")
    torch.manual_seed(0)
    save_trained(d, make_backbone("resnet18", 8, pretrained=False), {"car": torch.randn(7, 4, 4, 8)},
                 torch.randn(5, 8), 5.0)
    return d


def _copy_payload(trained_dir, tmp_path, **change):
    payload = torch.load(trained_dir / "model.pt", weights_only=True)
    payload.update(change)
    torch.save(payload, tmp_path / "model.pt")
    return payload


def test_truncated_or_corrupt_training_model_names_the_path(trained_dir, tmp_path):
    from ntdm.io import CorruptFileError
    from ntdm.training.artifacts import load_trained

    data = (trained_dir / "model.pt").read_bytes()
    for i, junk in enumerate((data[: len(data) // 2], data[:100], b"", b"not a torch file at all")):
        d = tmp_path / str(i)
        d.mkdir()
        (d / "model.pt").write_bytes(junk)
        with pytest.raises(CorruptFileError, match=rf"^{d / 'model.pt'}: not a readable trained model .*"
                                                   r"truncated or corrupt.*delete it and retrain"):
            load_trained(d)
    assert issubclass(CorruptFileError, ValueError)


def test_training_model_state_dict_mismatch_names_the_keys(trained_dir, tmp_path):
    from ntdm.training.artifacts import load_trained

    p = _copy_payload(trained_dir, tmp_path)
    sd = p["backbone"]["state_dict"]
    first = next(iter(sd))
    sd["extra.weight"] = sd.pop(first)
    torch.save(p, tmp_path / "model.pt")
    with pytest.raises(ValueError, match=rf"model\.pt: field 'backbone\.state_dict' does not match .*missing keys "
                                         rf"\['{first}'\].*unexpected keys \['extra\.weight'\]"):
        load_trained(tmp_path)
    p["backbone"]["feature_dim"] = 16  # heads of another size: a shape mismatch
    sd[first] = sd.pop("extra.weight")
    torch.save(p, tmp_path / "model.pt")
    with pytest.raises(ValueError, match=r"field 'backbone\.state_dict' does not match.*shapes \(file vs model\)"):
        load_trained(tmp_path)


def test_nan_texture_in_a_checkpoint_is_refused_at_load_naming_the_category(trained_dir, tmp_path):
    from ntdm.training.artifacts import load_trained

    tex = torch.randn(7, 4, 4, 8)
    tex[0, 0, 0, 0] = float("nan")
    _copy_payload(trained_dir, tmp_path, textures={"car": tex})
    with pytest.raises(ValueError, match=r"model\.pt: texture 'car': expected finite values, got 1 NaN or inf"):
        load_trained(tmp_path)


@pytest.mark.parametrize("field,value", [("temperature", float("nan")), ("temperature", 0.0),
                                         ("temperature", -1.0), ("temperature", "5"), ("stride", 0),
                                         ("stride", 8.5), ("stride", True)])
def test_checkpoint_temperature_and_stride_are_validated(trained_dir, tmp_path, field, value):
    from ntdm.training.artifacts import load_trained

    _copy_payload(trained_dir, tmp_path, **{field: value})
    expected = "a finite number > 0" if field == "temperature" else "a positive int"
    with pytest.raises(ValueError, match=rf"model\.pt: field '{field}': expected {expected}, got"):
        load_trained(tmp_path)


def test_good_checkpoint_still_loads(trained_dir):
    from ntdm.training.artifacts import load_trained

    m = load_trained(trained_dir)
    assert m.categories == ["car"] and m.temperature == 5.0 and m.stride == 8


@pytest.fixture(scope="module")
def shape_dir(tmp_path_factory):
    from ntdm.geometry.deformable import DeformableMesh

    d = tmp_path_factory.mktemp("shapes") / "car"
    DeformableMesh(2, "car", level=1, hidden=8, layers=1).save(d)
    return d


def test_truncated_shape_model_names_the_path(shape_dir, tmp_path):
    from ntdm.geometry.deformable import DeformableMesh, load_shape_models
    from ntdm.io import CorruptFileError

    d = tmp_path / "car"
    d.mkdir()
    data = (shape_dir / "model.pt").read_bytes()
    (d / "model.pt").write_bytes(data[: len(data) // 3])
    with pytest.raises(CorruptFileError, match=rf"^{d / 'model.pt'}: not a readable deformable mesh model .*"
                                               r"refit it \(`ntdm fit-shapes`\)"):
        DeformableMesh.load(d)
    with pytest.raises(CorruptFileError, match="model.pt: not a readable"):
        load_shape_models(tmp_path)


def test_shape_model_state_dict_mismatch_and_nan_weights(shape_dir, tmp_path):
    from ntdm.geometry.deformable import DeformableMesh

    p = torch.load(shape_dir / "model.pt", weights_only=True)
    p["state_dict"].pop("log_scale")
    torch.save(p, tmp_path / "model.pt")
    with pytest.raises(ValueError, match=r"model\.pt: field 'state_dict' does not match .*missing keys \['log_scale'\]"):
        DeformableMesh.load(tmp_path)
    p = torch.load(shape_dir / "model.pt", weights_only=True)
    p["state_dict"]["log_scale"][0] = float("nan")
    torch.save(p, tmp_path / "model.pt")
    with pytest.raises(ValueError, match=r"model\.pt: field 'state_dict': expected finite values, got NaN or inf "
                                         r"in \['log_scale'\]"):
        DeformableMesh.load(tmp_path)
    assert DeformableMesh.load(shape_dir).latent_dim == 2


def test_cad_index_above_the_number_of_cad_models_names_the_annotation(shape_dir, tmp_path):
    from ntdm.geometry.deformable import DeformableMesh
    from ntdm.training import TrainConfig
    from ntdm.training.views import prepare_views

    shapes = {"car": DeformableMesh.load(shape_dir)}
    item = {"category": "car", "cad_index": 3, "camera": Camera.from_pose(0.0, 0.0, 0.0, 5.0, 64, 64, focal=300.0)}

    class OneItem:
        def __len__(self):
            return 1

        def __getitem__(self, i):
            return item

        def annotation_path(self, i):
            return tmp_path / "annotations" / "car" / "x.npz"

    with pytest.raises(ValueError, match=r"annotations/car/x\.npz: field 'cad_index': expected 1\.\.2 \(the CAD "
                                         r"models of the 'car' shape model\), got 3"):
        prepare_views(OneItem(), shapes, "raster", TrainConfig())
    with pytest.raises(ValueError, match=r"^cad_index: expected 1\.\.2 for category 'car', got 3"):
        shapes["car"].one_hot(3)


# ---- The command line ----

def test_cli_prints_bad_input_by_name_without_a_traceback(tmp_path, capsys):
    from ntdm.cli import main

    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "model.pt").write_bytes(b"truncated")
    (tmp_path / "data" / "val" / "lists").mkdir(parents=True)
    rc = main(["infer", "--data", str(tmp_path / "data"), "--model", str(tmp_path / "run"),
               "--shapes", str(tmp_path / "shapes"), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("ntdm infer: error: ") and "model.pt" in err and "Traceback" not in err
    assert "not a readable trained model" in err and len(err.strip().splitlines()) == 1  # one line, no stack


# ---- Dtypes (found by hand after the hypothesis run: double verts or cameras crashed) ----

DTYPES = (torch.float16, torch.bfloat16, torch.float64, torch.int32, torch.int64)
INPUTS = ("verts", "template", "texture", "feature_map", "background", "camera", "faces")


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("name", "dtype"), [(n, d) for n in INPUTS for d in DTYPES
                                             if n != "camera" or d.is_floating_point])
def test_every_dtype_renders_or_is_refused_by_name(backend, name, dtype, good):
    r = make_renderer(backend, H, W)
    a = dict(good)
    if name == "camera":
        a["camera"] = Camera.from_pose(torch.tensor(0.2, dtype=dtype), 0.1, 0.0, 5.0, H, W, focal=100.0)
    else:
        a[name] = a[name].to(dtype)
    for call in (lambda: _render(r, a, bg=a["background"]), lambda: _similarity(r, a),
                 lambda: r.gbuffer(a["verts"], a["faces"], a["template"], a["camera"])):
        try:
            out = call()
        except ValueError as err:
            assert str(err).split(":")[0] in (name, "camera.azimuth"), str(err)
            continue
        assert all(bool(torch.isfinite(v).all()) for v in out if v.is_floating_point())


@pytest.mark.parametrize("dtype", [d for d in DTYPES if not d.is_floating_point])
def test_an_integer_camera_is_refused_where_it_is_made(dtype):
    """An integer pose never reaches a renderer: the camera refuses it, naming the field."""
    for field in ("azimuth", "distance"):
        pose = {"azimuth": 0.2, "elevation": 0.1, "theta": 0.0, "distance": 5.0, field: torch.tensor(1, dtype=dtype)}
        with pytest.raises(ValueError, match=rf"^camera\.{field}: expected a floating-point tensor, got {dtype}$"):
            Camera.from_pose(**pose, height=H, width=W, focal=100.0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_feature_values_too_large_for_float32_products_are_refused(backend, good):
    # Found by the hypothesis run: a finite background of 1e38 made f . beta overflow to inf.
    r = make_renderer(backend, H, W)
    with pytest.raises(ValueError, match=r"^background: expected values of magnitude <= 1e\+06 \(unit features\), "
                                         r"got max \|value\| 1e\+38"):
        _similarity(r, good, background=torch.full((3,), 1e38))
    with pytest.raises(ValueError, match=r"^feature_map: expected values of magnitude <= 1e\+06"):
        _similarity(r, good, feature_map=good["feature_map"] * 1e30)
    with pytest.raises(ValueError, match=r"^texture: expected values of magnitude <= 1e\+06 \(unit features\), got range"):
        _render(r, good, texture=good["texture"] * 1e20)
    with pytest.raises(ValueError, match=r"^(feature_map: expected at least 1 channel|texture: expected 0 channels)"):
        _similarity(r, good, feature_map=torch.zeros(0, H, W), background=torch.zeros(0))

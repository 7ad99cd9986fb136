"""Property-based tests (hypothesis) of the public entry points and the loaders (issue 17).

Random shapes, dtypes, NaN/inf, empty and huge values go into ``Camera``, the renderers'
``render`` / ``similarity`` / ``gbuffer`` (both backends), ``check_image``, the annotation ``.npz``
reader and the image reader, and corrupt bytes into the files. Whatever comes in, the only
exceptions that may come out are the documented ones: ValueError (AnnotationError and
CorruptFileError are ValueErrors) and FileNotFoundError. The example counts are bounded and
derandomised (the same examples every run), so that all of these take well under a minute.
"""
import importlib
import io
import math

import numpy as np
import pytest
import torch
from _raster_threads import one_thread  # noqa: F401  (autouse fixture)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ntdm.camera import Camera
from ntdm.renderer import make_renderer
from ntdm.template import icosphere

H, W = 8, 10
DOCUMENTED = (ValueError, FileNotFoundError)
SETTINGS = dict(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

try:
    importlib.import_module("ntdm.mi_integrator.renderer")
    BACKENDS = ["raster", "mitsuba"]
except Exception:  # noqa: BLE001 - Mitsuba may be unavailable here
    BACKENDS = ["raster"]

SPECIAL = [float("nan"), float("inf"), -float("inf"), 0.0, -0.0, 1e30, -1e30, 1e-30]
floats = st.one_of(st.floats(-10, 10, allow_nan=False), st.sampled_from(SPECIAL))


# ---- Camera ----

@settings(max_examples=150, **SETTINGS)
@given(az=floats, el=floats, th=floats, d=floats, focal=floats, px=floats, py=floats,
       h=st.integers(-2, 50), w=st.integers(-2, 50))
def test_camera_accepts_only_what_it_can_render(az, el, th, d, focal, px, py, h, w):
    try:
        cam = Camera.from_pose(az, el, th, d, h, w, focal=focal, principal=[px, py])
    except ValueError as err:
        assert str(err).startswith("camera.")
        return
    values = [az, el, th, d, focal, px, py]
    assert all(math.isfinite(v) for v in values) and d > 0 and focal > 0 and h >= 1 and w >= 1
    assert bool(torch.isfinite(cam.rotation()).all())


# ---- Renderer entry points ----

_T, _F = icosphere(1)
BASE = dict(verts=_T * 0.3, faces=_F, template=_T,
            texture=torch.randn(7, 4, 4, 3, generator=torch.Generator().manual_seed(0)),
            feature_map=torch.randn(3, H, W, generator=torch.Generator().manual_seed(1)), background=torch.ones(3))


def _special_tensor(draw, t: torch.Tensor) -> torch.Tensor:
    """``t`` with a few entries replaced by special values, or rescaled, or retyped."""
    t = t.clone()
    kind = draw(st.sampled_from(["poke", "scale", "dtype", "empty", "shape"]))
    if kind == "poke" and t.numel():
        for _ in range(draw(st.integers(1, 3))):
            value = draw(st.sampled_from(SPECIAL if t.is_floating_point() else [-1, 10**6, 2**40]))
            t.view(-1)[draw(st.integers(0, t.numel() - 1))] = value
    elif kind == "scale":
        t = t * draw(st.sampled_from([0.0, 1e-20, 1e20, -1.0, 1e38] if t.is_floating_point() else [0, -1, 1000]))
    elif kind == "dtype":
        t = t.to(draw(st.sampled_from([torch.float64, torch.float16, torch.int64, torch.int32, torch.bool,
                                       torch.uint8])))
    elif kind == "empty":
        t = t[:0]
    else:
        shape = list(t.shape)
        axis = draw(st.integers(0, len(shape) - 1))
        shape[axis] = draw(st.integers(0, 9))
        g = torch.Generator().manual_seed(draw(st.integers(0, 2 ** 16)))  # reproducible from the example
        t = torch.randn(shape, generator=g) if t.is_floating_point() else torch.randint(0, 50, shape, generator=g)
    return t


@st.composite
def render_inputs(draw):
    args = dict(BASE)
    for name in draw(st.sets(st.sampled_from(sorted(BASE)), min_size=0, max_size=2)):
        if name == "faces" and draw(st.booleans()):
            f = args["faces"].clone()
            kind = draw(st.sampled_from(["repeat", "drop", "range", "negative"]))
            i = draw(st.integers(0, f.shape[0] - 1))
            if kind == "repeat":
                f[i, 1] = f[i, 0]
            elif kind == "drop":
                f = torch.cat([f[:i], f[i + 1:]])
            elif kind == "range":
                f[i, 2] = args["verts"].shape[0] + draw(st.integers(0, 5))
            else:
                f[i, 0] = -draw(st.integers(1, 5))
            args[name] = f
        else:
            args[name] = _special_tensor(draw, args[name])
    args["camera"] = Camera.from_pose(draw(st.floats(-3, 3)), draw(st.floats(-1.5, 1.5)), draw(st.floats(-3, 3)),
                                      draw(st.sampled_from([0.05, 0.2, 1.0, 5.0, 1e6])), H, W,
                                      focal=draw(st.sampled_from([1e-3, 10.0, 100.0, 1e6])))
    args["verb"] = draw(st.sampled_from(["render", "similarity", "gbuffer"]))
    return args


def _call(r, a):
    if a["verb"] == "render":
        return r.render(a["verts"], a["faces"], a["template"], a["texture"], a["camera"], a["background"])
    if a["verb"] == "similarity":
        return r.similarity(a["verts"], a["faces"], a["template"], a["texture"], a["camera"], a["feature_map"],
                            a["background"])
    return r.gbuffer(a["verts"], a["faces"], a["template"], a["camera"])


OUTCOMES = {"error": 0, "rendered": 0}


@pytest.fixture(scope="module", params=BACKENDS)
def renderer(request):
    OUTCOMES.update(error=0, rendered=0)
    yield make_renderer(request.param, H, W)
    # The strategy must reach both sides: valid inputs that render and bad ones that are refused.
    assert OUTCOMES["rendered"] >= 5 and OUTCOMES["error"] >= 5, OUTCOMES


@settings(max_examples=300, **SETTINGS)
@given(a=render_inputs())
def test_renderers_give_finite_outputs_or_a_documented_error(renderer, a):
    try:
        out = _call(renderer, a)
    except DOCUMENTED as err:
        OUTCOMES["error"] += 1
        assert str(err).split(":")[0] in {"verts", "faces", "template", "texture", "feature_map", "background",
                                          "camera", "camera.distance", "mode"} or "batch" in str(err), str(err)
        return
    OUTCOMES["rendered"] += 1
    for name, value in out._asdict().items():
        if value.is_floating_point():
            assert bool(torch.isfinite(value).all()), f"{renderer.backend} {a['verb']}: non-finite {name}"


# ---- Images into inference ----

@settings(max_examples=80, **SETTINGS)
@given(shape=st.lists(st.integers(0, 40), min_size=1, max_size=4),
       dtype=st.sampled_from([torch.float32, torch.float64, torch.float16, torch.uint8, torch.int64, torch.bool]),
       scale=st.sampled_from([1.0, 255.0, -1.0, 1e30]), special=st.sampled_from([None] + SPECIAL),
       seed=st.integers(0, 2 ** 16))
def test_check_image_accepts_only_finite_unit_range_float_images(shape, dtype, scale, special, seed):
    from ntdm.inference.pipeline import check_image

    img = (torch.rand(shape, dtype=torch.float64, generator=torch.Generator().manual_seed(seed)) * scale).to(dtype)
    if special is not None and img.numel() and img.is_floating_point():
        img.view(-1)[0] = special
    try:
        check_image(img, 8)
    except ValueError as err:
        assert str(err).startswith("image: expected")
        return
    assert img.dim() == 3 and img.shape[0] == 3 and img.is_floating_point()
    assert bool(torch.isfinite(img).all()) and float(img.min()) >= -1e-3 and float(img.max()) <= 1 + 1e-3


# ---- Annotation files ----

def _valid_npz_fields():
    from ntdm.data.annotations import REQUIRED

    fields = {k: 1.0 for k in REQUIRED}
    fields.update(cad_index=1, distance=5.0, px=5.0, py=4.0, category="car")
    return fields


VALUES = st.one_of(
    st.sampled_from(SPECIAL + [-1, 0, 1, 2.5, True, "text", b"bytes", None]),
    st.builds(lambda n, d: np.zeros(n, d), st.integers(0, 3), st.sampled_from([np.float32, np.int8, np.bool_])),
    st.builds(lambda n: np.full((n, n), np.nan), st.integers(0, 3)),
    st.just(np.array([{"a": 1}], dtype=object)),
)


@settings(max_examples=120, **SETTINGS)
@given(change=st.dictionaries(st.sampled_from(sorted(_valid_npz_fields()) + ["amodal_mask", "occluder_mask",
                                                                           "principal", "box", "occlusion"]),
                              VALUES, max_size=4),
       drop=st.sets(st.sampled_from(sorted(_valid_npz_fields())), max_size=2),
       corrupt=st.sampled_from([None, "truncate", "flip", "garbage", "empty"]), cut=st.floats(0, 1))
def test_annotation_reader_raises_only_annotation_errors(tmp_path, change, drop, corrupt, cut):
    from ntdm.data.annotations import AnnotationError, read_annotation

    fields = {k: v for k, v in {**_valid_npz_fields(), **change}.items() if k not in drop}
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v, dtype=object) if v is None else v for k, v in fields.items()})
    data = buf.getvalue()
    if corrupt == "truncate":
        data = data[: int(len(data) * cut)]
    elif corrupt == "flip" and data:
        i = int((len(data) - 1) * cut)
        data = data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1:]
    elif corrupt == "garbage":
        data = bytes(np.random.default_rng(int(cut * 1e6)).integers(0, 256, 200, dtype=np.uint8))
    elif corrupt == "empty":
        data = b""
    path = tmp_path / "a.npz"
    path.write_bytes(data)
    try:
        ann = read_annotation(path, (8, 10))
    except AnnotationError as err:
        assert str(err).startswith(f"{path}: ")
        return
    assert math.isfinite(ann.azimuth) and ann.distance > 0 and ann.focal > 0 and ann.cad_index >= 1
    assert np.isfinite(ann.principal).all()


# ---- Image files ----

def _encoded(fmt: str) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.random.default_rng(0).integers(0, 256, (12, 14, 3), dtype=np.uint8)).save(buf, format=fmt)
    return buf.getvalue()


ENCODED = {fmt: _encoded(fmt) for fmt in ("PNG", "JPEG")}


@settings(max_examples=80, **SETTINGS)
@given(fmt=st.sampled_from(sorted(ENCODED)), corrupt=st.sampled_from(["truncate", "flip", "garbage", "header"]),
       cut=st.floats(0, 1), n=st.integers(1, 8))
def test_image_reader_raises_only_value_errors(tmp_path, fmt, corrupt, cut, n):
    from ntdm.data.dataset import read_image

    data = ENCODED[fmt]
    if corrupt == "truncate":
        data = data[: int(len(data) * cut)]
    elif corrupt == "flip":
        rng = np.random.default_rng(int(cut * 1e6))
        arr = bytearray(data)
        for i in rng.integers(0, len(arr), n):
            arr[i] ^= 0xFF
        data = bytes(arr)
    elif corrupt == "garbage":
        data = bytes(np.random.default_rng(int(cut * 1e6)).integers(0, 256, 50 * n, dtype=np.uint8))
    else:
        data = data[: 8 * n]  # a header and nothing else
    path = tmp_path / f"x.{fmt.lower()}"
    path.write_bytes(data)
    try:
        img = read_image(path)
    except ValueError as err:
        assert str(err).startswith(f"{path}: cannot decode the image")
        return
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3


# ---- Model files ----

@pytest.fixture(scope="module")
def shape_bytes(tmp_path_factory):
    from ntdm.geometry.deformable import DeformableMesh

    d = tmp_path_factory.mktemp("shape") / "car"
    DeformableMesh(2, "car", level=1, hidden=8, layers=1).save(d)
    return (d / "model.pt").read_bytes()


@settings(max_examples=100, **SETTINGS)
@given(corrupt=st.sampled_from(["truncate", "flip", "garbage"]), cut=st.floats(0, 1), n=st.integers(1, 16))
def test_a_corrupt_shape_model_raises_only_value_errors(tmp_path, shape_bytes, corrupt, cut, n):
    from ntdm.geometry.deformable import DeformableMesh

    if corrupt == "truncate":
        data = shape_bytes[: int(len(shape_bytes) * cut)]
    elif corrupt == "flip":
        arr = bytearray(shape_bytes)
        for i in np.random.default_rng(int(cut * 1e6)).integers(0, len(arr), n):
            arr[i] ^= 0xFF
        data = bytes(arr)
    else:
        data = bytes(np.random.default_rng(int(cut * 1e6)).integers(0, 256, 64 * n, dtype=np.uint8))
    d = tmp_path / "car"
    d.mkdir(exist_ok=True)
    (d / "model.pt").write_bytes(data)
    try:
        model = DeformableMesh.load(d)
    except ValueError as err:
        assert str(err).startswith(f"{d / 'model.pt'}: ")
        return
    verts = model(model.average_latent())  # a flip that survived: the model is still usable
    assert verts.shape == model.template.shape

"""Device plumbing: the device/variant rule, tensors keeping their device and dtype through the
renderers, the DLPack bridge (no numpy) reproducing the numpy conversions exactly, and
scripts/gpu_check.py refusing to run without a GPU."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from ntdm.camera import Camera
from ntdm.device import DEVICE_CHOICES, available_device, resolve_device
from ntdm.renderer import make_renderer
from ntdm.template import icosphere
from ntdm.variant import DeviceMismatchError, VariantError, check_device, select_variant, variant_for_device

ROOT = Path(__file__).resolve().parents[1]
H, W, C = 24, 30, 8
NO_GPU = not torch.cuda.is_available()


# ---- The rule ----

def test_variant_follows_the_device():
    assert variant_for_device("cpu") == "llvm_ad_rgb"
    assert variant_for_device(torch.device("cpu")) == "llvm_ad_rgb"
    assert variant_for_device("cuda") == "cuda_ad_rgb"
    assert variant_for_device(torch.device("cuda", 1)) == "cuda_ad_rgb"
    with pytest.raises(ValueError, match="no Mitsuba variant"):
        variant_for_device("meta")


def test_resolve_device():
    assert DEVICE_CHOICES == ("auto", "cpu", "cuda")
    assert resolve_device("cpu") == torch.device("cpu")
    auto = torch.device("cuda") if torch.cuda.is_available() else torch.device("cpu")
    assert resolve_device("auto") == auto and resolve_device(None) == auto
    with pytest.raises(ValueError, match="expected"):
        resolve_device("gpu")
    with pytest.raises(ValueError, match="expected cpu or cuda"):
        resolve_device("meta")


@pytest.mark.skipif(not NO_GPU, reason="needs a machine where torch sees no GPU")
def test_asking_for_cuda_without_a_gpu_is_a_clear_error():
    with pytest.raises(ValueError, match="torch sees no GPU"):
        resolve_device("cuda")


@pytest.mark.skipif(not NO_GPU, reason="the default variant is cuda_ad_rgb where torch sees a GPU")
def test_the_default_variant_is_the_default_devices():
    assert select_variant() == "llvm_ad_rgb"


def test_a_tensor_on_the_other_device_than_the_variant_is_refused():
    select_variant("llvm_ad_rgb")
    check_device(torch.zeros(3), "x")  # CPU tensor, LLVM variant: fine
    # A tensor that is not on the CPU (meta stands in for CUDA on a machine without a GPU).
    with pytest.raises(DeviceMismatchError, match="llvm_ad_rgb"):
        check_device(torch.zeros(3, device="meta"), "x")
    assert issubclass(DeviceMismatchError, ValueError) and issubclass(DeviceMismatchError, VariantError)
    from ntdm.mi_integrator.scene import to_float

    with pytest.raises(DeviceMismatchError, match="verts is on meta"):
        to_float(torch.zeros(3, device="meta"), "verts")


def test_one_process_uses_one_variant():
    assert select_variant("llvm_ad_rgb") == "llvm_ad_rgb"
    with pytest.raises(DeviceMismatchError, match="one process uses one device"):
        select_variant("cuda_ad_rgb")


def test_camera_dot_to_moves_every_tensor_field():
    cam = Camera.from_pose(0.3, 0.2, 0.1, 5.0, H, W, focal=200.0)
    assert cam.to("cpu") is cam and cam.device == torch.device("cpu")
    moved = cam.to("meta")  # meta stands in for CUDA on a machine without a GPU
    for name in ("azimuth", "elevation", "theta", "distance", "principal"):
        assert getattr(moved, name).device.type == "meta"
    assert (moved.height, moved.width, moved.focal) == (cam.height, cam.width, cam.focal)


def test_from_pose_puts_every_field_on_the_device_and_keeps_the_graph():
    a = torch.tensor(0.3, requires_grad=True)
    cam = Camera.from_pose(a, torch.tensor(0.2), 0.1, 5.0, H, W, focal=200.0, principal=[14.0, 11.0],
                           device="meta")
    assert {getattr(cam, n).device.type for n in ("azimuth", "elevation", "theta", "distance", "principal")} == {"meta"}
    assert cam.azimuth.requires_grad  # moved with .to: still differentiable in a
    assert Camera.from_pose(0.3, 0.2, 0.1, 5.0, H, W).device == torch.device("cpu")  # default: the CPU


def test_icosphere_builds_on_the_device():
    v, f = icosphere(1, device="meta")
    assert v.device.type == f.device.type == "meta" and v.shape == (42, 3) and f.dtype == torch.int64
    v64, _ = icosphere(1, dtype=torch.float64)
    assert v64.device == torch.device("cpu") and v64.dtype == torch.float64


@pytest.mark.skipif(not NO_GPU, reason="needs a machine where torch sees no GPU")
@pytest.mark.parametrize("ask", [
    lambda: Camera.from_pose(0.3, 0.2, 0.1, 5.0, H, W).to("cuda"),
    lambda: Camera.from_pose(0.3, 0.2, 0.1, 5.0, H, W, device="cuda"),
    lambda: icosphere(1, device="cuda"),
    lambda: available_device("cuda:0"),
])
def test_the_public_api_refuses_cuda_without_a_gpu_with_a_value_error(ask):
    # torch itself raises a bare AssertionError ("Torch not compiled with CUDA enabled") here
    with pytest.raises(ValueError, match="torch sees no GPU"):
        ask()


def test_available_device_names_a_bad_device():
    assert available_device("meta") == torch.device("meta")
    with pytest.raises(ValueError, match="expected one of"):
        available_device("gpu")


def test_the_documented_device_example_runs_on_the_cpu():
    """docs/conventions.md, "Devices": the code block runs as written and does what it says."""
    text = (ROOT / "docs" / "conventions.md").read_text().split("## Devices", 1)[1]
    code = text.split("```python\n", 1)[1].split("```", 1)[0]
    scope: dict = {}
    exec(compile(code, "conventions.md", "exec"), scope)  # noqa: S102 - the project's own documentation
    out, verts, mask = scope["out"], scope["verts"], scope["mask"]
    assert out.features.device == verts.grad.device == torch.device(scope["device"])
    assert isinstance(mask, np.ndarray) and mask.shape == (40, 50) and 0 < mask.sum() < mask.size
    assert float(verts.grad.abs().sum()) > 0


# ---- Devices and dtypes through the renderers ----

def _scene(dtype=torch.float32):
    g = torch.Generator().manual_seed(0)
    template, faces = icosphere(2)
    verts = (template * torch.tensor([0.6, 0.45, 0.35])).to(dtype)
    texture = torch.nn.functional.normalize(torch.randn(7, 8, 8, C, generator=g), dim=-1)
    fmap = torch.nn.functional.normalize(torch.randn(C, H, W, generator=g), dim=0)
    beta = torch.nn.functional.normalize(torch.randn(C, generator=g), dim=0)
    cam = Camera.from_pose(0.4, 0.25, 0.1, 5.0, H, W, focal=0.8 * W / (2 * 0.6 / 5.0))
    return verts, faces, template, texture, fmap, beta, cam


def _settings(backend):
    return {"spp": 4, "sppp": 1, "vary_seed": False} if backend == "mitsuba" else {}


@pytest.mark.parametrize("backend", ["mitsuba", "raster"])
def test_outputs_and_gradients_keep_device_and_dtype(backend):
    dtype = torch.float32  # ntdm.renderer: float32 vertices (the camera is float32 too)
    verts, faces, template, texture, fmap, beta, cam = _scene(dtype)
    r = make_renderer(backend, H, W, **_settings(backend))
    v = verts.clone().requires_grad_(True)
    out = r.render(v, faces, template, texture, cam)
    for name, t in out._asdict().items():
        assert t.device == verts.device, name
    assert out.features.shape == (C, H, W) and out.features.dtype == torch.float32
    assert out.mask.dtype == torch.float32 and out.face.dtype == torch.int64
    assert out.uv.dtype == out.normal.dtype == out.depth.dtype == torch.float32
    (g,) = torch.autograd.grad((out.features.sum() + out.mask.sum()), [v])
    assert g.device == verts.device and g.dtype == dtype and bool(torch.isfinite(g).all()) and float(g.abs().sum()) > 0

    sim = r.similarity(v, faces, template, texture, cam, fmap, beta)
    assert sim.score.dtype == torch.float32 and sim.foreground.dtype == torch.bool
    assert sim.mask.dtype == torch.float32 and sim.loss.shape == ()
    (g,) = torch.autograd.grad(sim.loss, [v])
    assert g.device == verts.device and g.dtype == dtype and float(g.abs().sum()) > 0

    gb = r.gbuffer(verts, faces, template, cam)
    assert gb.hit.dtype == torch.bool and gb.face.dtype == torch.int64
    assert gb.uv.dtype == gb.normal.dtype == gb.depth.dtype == torch.float32
    assert all(t.device == verts.device for t in gb)


# ---- The DLPack bridge ----

def test_dlpack_conversions_equal_the_numpy_ones_bit_for_bit():
    from ntdm.mi_integrator.bridge import _torch
    from ntdm.mi_integrator.scene import dr, mi, to_float

    g = torch.Generator().manual_seed(1)
    x = torch.randn(5, 7, 3, generator=g).permute(2, 0, 1)  # not contiguous
    ref = mi.Float(np.ascontiguousarray(x.numpy(), dtype=np.float32).ravel())  # the previous conversion
    got = to_float(x)
    assert dr.width(got) == x.numel() and bool(dr.all(got == ref))
    assert bool(dr.all(to_float(x.double()) == ref))  # float64 -> float32 as numpy rounds it

    img = mi.TensorXf(ref, shape=(3, 5, 7))
    assert torch.equal(_torch(img, (3, 5, 7)), torch.as_tensor(np.array(img)))
    vec = mi.Point2f(mi.Float([1.0, 2.0, 3.0]), mi.Float([4.0, 5.0, 6.0]))
    assert torch.equal(_torch(vec, (2, 3)), torch.as_tensor(np.array(vec)).reshape(2, 3))
    for arr in (mi.Bool([True, False, True]), mi.Int32([1, -1, 7])):
        assert torch.equal(_torch(arr, (3,)), torch.as_tensor(np.array(arr)))


def test_renderer_outputs_equal_the_integrators_arrays():
    """The torch outputs are the integrator's own numbers (no conversion error): a detached render
    through the renderer equals the integrator's image read back through numpy."""
    from ntdm.mi_integrator import bridge

    verts, faces, template, texture, fmap, beta, cam = _scene()
    r = make_renderer("mitsuba", H, W, spp=4, sppp=1, vary_seed=False)
    out = r.render(verts, faces, template, texture, cam)
    v_cam, rot, _ = r._camera_frame(verts, cam, texture.shape[0])
    job = r._job(v_cam, faces, template, texture, cam, torch.zeros(C))
    bridge._setup(job, v_cam, rot, attach=False)
    img = np.array(job.integrator.render_features(job.scene.scene, job.scene.sensor, job.seed, job.spp))
    assert torch.equal(out.features, torch.as_tensor(img[..., :C]).permute(2, 0, 1))
    assert torch.equal(out.mask, torch.as_tensor(img[..., C]))


@pytest.mark.parametrize("verb", ["render", "similarity"])
def test_backward_reusing_the_forward_scene_equals_backward_that_sets_it_again(verb):
    """One render: the backward pass reuses the forward's scene (BVH, normals). A batch of two
    equal items: the backward of the first item finds the scene holding the second's copy and
    sets the vertices again. With common random numbers both give the same gradient."""
    verts, faces, template, texture, fmap, beta, cam = _scene()

    def grad(batch: int) -> torch.Tensor:
        r = make_renderer("mitsuba", H, W, spp=4, sppp=1, vary_seed=False)
        v = verts.clone().requires_grad_(True)
        vb = v.expand(batch, -1, -1) if batch > 1 else v
        if verb == "render":
            out = r.render(vb, faces, template, texture, cam)
            loss = (out.features.sum(-3) * torch.linspace(0.5, 1.5, W)).sum() + out.mask.sum()
        else:
            loss = r.similarity(vb, faces, template, texture, cam, fmap, beta).loss.sum()
        (g,) = torch.autograd.grad(loss, [v])
        return g

    single, double = grad(1), grad(2)
    assert float(single.abs().max()) > 0
    torch.testing.assert_close(double, 2 * single, rtol=1e-5, atol=1e-6 * float(single.abs().max()))


# ---- Defaults and scripts ----

def test_training_defaults_to_the_mitsuba_backend():
    from ntdm.training import TrainConfig

    assert TrainConfig().renderer == "mitsuba"


@pytest.mark.skipif(not NO_GPU, reason="checks the refusal on a machine without a GPU")
def test_gpu_check_fails_clearly_without_a_gpu(tmp_path):
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "gpu_check.py"), "--json", str(tmp_path / "x.json")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert "torch sees no GPU" in p.stderr
    assert not (tmp_path / "x.json").exists()


def test_mitsuba_gbuffer_is_bit_reproducible():
    """Training caches G-buffers: they must not change between runs. Mitsuba's own smooth normals
    are summed with atomics (their last bits vary between calls); the G-buffer's are not."""
    verts, faces, template, texture, fmap, beta, cam = _scene()
    r = make_renderer("mitsuba", H, W)
    ref = r.gbuffer(verts, faces, template, cam)
    for _ in range(8):
        g = r.gbuffer(verts * 1.0, faces, template, cam)
        assert all(torch.equal(a, b) for a, b in zip(ref, g))

"""The two torch <-> Dr.Jit bridges (ntdm.mi_integrator.bridge): "autograd" (hand-written
torch.autograd.Functions) and "drwrap" (dr.wrap around Dr.Jit custom operations) run the same
passes, so on the same scene, samples and incoming gradients they must give the same images and
G-buffers bit for bit, and the same gradients up to the summation order of Dr.Jit's atomic
scatters (relative 1e-5: float32 sums of ~1e3 terms reordered differ by a few ulp of the total).

Scenes: the Mitsuba tests' ellipsoid (tests/_mitsuba_helpers.py, 32 x 40, 8 channels) and the
input tests' icosphere shared by both backends (tests/_backends.py, 12 x 16, 3 channels).
"""
from __future__ import annotations

import pytest
import torch
from _backends import INPUT_H, INPUT_W, good_inputs
from _mitsuba_helpers import FOCAL, H, W, ellipsoid, smooth_texture

from ntdm.camera import Camera
from ntdm.renderer import make_renderer

pytest.importorskip("ntdm.mi_integrator.renderer")
from ntdm.mi_integrator import bridge  # noqa: E402 - after the skip: needs a Mitsuba variant

POSE = (0.4, 0.25, 0.1, 5.0)


def _mitsuba_scene() -> dict:
    template, faces, verts = ellipsoid(3)
    g = torch.Generator().manual_seed(3)
    C = 8
    return dict(verts=verts, faces=faces, template=template, texture=smooth_texture(7, 16, C),
                feature_map=torch.nn.functional.normalize(torch.randn(C, H, W, generator=g), dim=0),
                background=torch.nn.functional.normalize(torch.randn(C, generator=g), dim=0),
                height=H, width=W, focal=FOCAL)


def _shared_scene() -> dict:
    torch.manual_seed(0)  # good_inputs draws its texture and feature map from the global generator
    s = good_inputs()
    return dict(verts=s["verts"], faces=s["faces"], template=s["template"], texture=s["texture"],
                feature_map=s["feature_map"], background=s["background"], height=INPUT_H, width=INPUT_W,
                focal=s["camera"].focal)


SCENES = {"mitsuba_helpers": _mitsuba_scene, "backends_inputs": _shared_scene}


def _weights(shape: tuple[int, ...], seed: int) -> torch.Tensor:
    """Fixed positive loss weights around 1 (an incoming gradient that is not all ones)."""
    return 0.5 + torch.rand(shape, generator=torch.Generator().manual_seed(seed))


def _run(name: str, verb: str, which: str, attached_forward: bool = True) -> dict:
    """One forward and backward of ``verb`` through bridge ``which``: outputs, G-buffer and the
    gradients w.r.t. the object vertices, the azimuth and a tensor temperature."""
    s = SCENES[name]()
    temperature = torch.tensor(5.0, requires_grad=True)
    r = make_renderer("mitsuba", s["height"], s["width"], spp=4, sppp=1, vary_seed=False, seed=11,
                      temperature=temperature)
    verts = s["verts"].clone().requires_grad_(True)
    azimuth = torch.tensor(POSE[0], requires_grad=True)
    cam = Camera.from_pose(azimuth, *POSE[1:], s["height"], s["width"], focal=s["focal"])
    b = s["texture"].shape[0]
    v_cam, rot, _ = r._camera_frame(verts, cam, b)
    job = r._job(v_cam, s["faces"], s["template"], s["texture"], cam, s["background"])
    if verb == "features":
        img = bridge.feature_image(job, v_cam, rot, r._temperature, bridge=which)
    else:
        f, offset, gain, pw = r._pixel_weights(s["feature_map"], s["background"], use_max=True)
        img = bridge.similarity_image(job, v_cam, rot, r._temperature, f, offset, gain, True, pw=pw,
                                      attached_forward=attached_forward, bridge=which)
    loss = (img * _weights(tuple(img.shape), seed=5)).sum()
    grads = torch.autograd.grad(loss, [verts, azimuth, temperature])
    return {"image": img.detach(), "gbuffer": dict(job.gbuffer), "grads": grads}


@pytest.mark.parametrize("name", sorted(SCENES))
@pytest.mark.parametrize("verb,attached_forward", [("features", True), ("similarity", True),
                                                   ("similarity", False)])
def test_both_bridges_give_the_same_outputs_and_gradients(name, verb, attached_forward):
    a = _run(name, verb, "autograd", attached_forward)
    d = _run(name, verb, "drwrap", attached_forward)
    assert torch.equal(a["image"], d["image"])
    assert a["gbuffer"].keys() == d["gbuffer"].keys()
    assert all(torch.equal(a["gbuffer"][k], d["gbuffer"][k]) for k in a["gbuffer"])
    for ga, gd, what in zip(a["grads"], d["grads"], ("verts", "azimuth", "temperature")):
        assert ga.shape == gd.shape and bool(torch.isfinite(ga).all()), what
        scale = float(ga.abs().max())
        assert scale > 0, f"{what}: no gradient reached it"
        torch.testing.assert_close(gd, ga, rtol=1e-5, atol=1e-5 * scale, msg=what)


def test_the_drwrap_bridge_leaves_inputs_without_grad_alone():
    """Nothing requires grad: the render is the same and no graph is kept (no backward possible)."""
    s = _mitsuba_scene()
    r = make_renderer("mitsuba", H, W, spp=4, sppp=1, vary_seed=False)
    cam = Camera.from_pose(*POSE, H, W, focal=FOCAL)
    v_cam, rot, _ = r._camera_frame(s["verts"], cam, 7)
    outs = []
    for which in bridge.BRIDGES:
        job = r._job(v_cam, s["faces"], s["template"], s["texture"], cam, s["background"])
        outs.append(bridge.feature_image(job, v_cam, rot, r._temperature, bridge=which))
    assert torch.equal(outs[0], outs[1]) and not outs[1].requires_grad


def test_an_unknown_bridge_is_refused():
    assert bridge.check_bridge("drwrap") == "drwrap"
    with pytest.raises(ValueError, match=r"bridge: expected one of \('autograd', 'drwrap'\), got 'dlpack'"):
        bridge.check_bridge("dlpack")


def test_the_bridge_timing_reports_both_bridges():
    """ntdm.experiments.bridge_timing (the decision record's numbers): both bridges timed, finite."""
    from ntdm.experiments.bridge_timing import BridgeConfig, time_bridges

    out = time_bridges(BridgeConfig("similarity", 12, 16, 3, q=4, level=1), iters=1)
    for which in bridge.BRIDGES:
        assert all(0 < out[which][k] < 60_000 for k in ("fwd_ms", "fwdbwd_ms")), out


# ---- The bridge as a renderer setting (MitsubaSettings.bridge) ----

def _through_renderer(which: str | None, verb: str, batch: int) -> dict:
    """One forward and backward of the renderer verb ``verb`` (``render`` or ``similarity``) on
    the shared scene with the ``bridge`` setting ``which`` (None: the default), ``batch``
    hypotheses (1: a lone one, whose similarity keeps its forward's graph; 2: a batch, whose
    similarity renders its attached pass in the backward): outputs and gradients w.r.t. the
    vertices, the azimuths and a tensor temperature."""
    s = _shared_scene()
    temperature = torch.tensor(5.0, requires_grad=True)
    extra = {} if which is None else {"bridge": which}
    r = make_renderer("mitsuba", s["height"], s["width"], spp=4, sppp=1, vary_seed=False, seed=11,
                      temperature=temperature, **extra)
    verts = s["verts"].clone().requires_grad_(True)
    azimuth = torch.full((batch,), POSE[0], requires_grad=True)
    # the hypotheses differ in elevation, so a batch is not one render twice
    elevation = POSE[1] + 0.1 * torch.arange(batch, dtype=torch.float32)
    cam = Camera(azimuth, elevation, torch.full((batch,), POSE[2]), torch.full((batch,), POSE[3]),
                 torch.tensor([[s["width"] / 2, s["height"] / 2]]).expand(batch, 2), s["height"], s["width"],
                 s["focal"])
    v = verts.expand(batch, *verts.shape)
    if verb == "render":
        out = r.render(v, s["faces"], s["template"], s["texture"], cam, s["background"])
        images = {"features": out.features, "mask": out.mask}
        loss = (out.features * _weights(tuple(out.features.shape), seed=5)).sum() + out.mask.sum()
    else:
        out = r.similarity(v, s["faces"], s["template"], s["texture"], cam, s["feature_map"], s["background"])
        images = {"score": out.score, "foreground": out.foreground, "mask": out.mask}
        loss = (out.score * _weights(tuple(out.score.shape), seed=5)).sum() + out.loss.sum()
    grads = torch.autograd.grad(loss, [verts, azimuth, temperature])
    return {"images": {k: x.detach() for k, x in images.items()}, "grads": grads, "settings": r.settings}


@pytest.mark.parametrize("verb,batch", [("render", 1), ("similarity", 1), ("similarity", 2)])
def test_the_bridge_setting_gives_the_same_renders_and_gradients(verb, batch):
    """MitsubaSettings.bridge reaches both differentiable verbs: "drwrap" through
    ``make_renderer`` gives the default bridge's images bit for bit and its gradients up to the
    summation order of the atomic scatters (float32, as above)."""
    a = _through_renderer(None, verb, batch)
    d = _through_renderer("drwrap", verb, batch)
    assert (a["settings"].bridge, d["settings"].bridge) == (bridge.DEFAULT_BRIDGE, "drwrap") == ("autograd", "drwrap")
    assert a["images"].keys() == d["images"].keys()
    for k in a["images"]:
        assert torch.equal(a["images"][k], d["images"][k]), k
    for ga, gd, what in zip(a["grads"], d["grads"], ("verts", "azimuth", "temperature")):
        assert ga.shape == gd.shape and bool(torch.isfinite(ga).all()), what
        scale = float(ga.abs().max())
        assert scale > 0, f"{what}: no gradient reached it"
        torch.testing.assert_close(gd, ga, rtol=1e-5, atol=1e-5 * scale, msg=what)


def test_an_unknown_bridge_setting_is_refused_naming_the_setting():
    with pytest.raises(ValueError, match=r"MitsubaSettings.bridge: expected one of \['autograd', 'drwrap'\], "
                                         r"got 'dlpack'"):
        make_renderer("mitsuba", INPUT_H, INPUT_W, bridge="dlpack")


def test_bench_render_refuses_a_bridge_without_a_mitsuba_config():
    from _scripts import load_script

    bench = load_script("bench_render")
    with pytest.raises(SystemExit) as e:
        bench.main(["--backend", "raster", "--bridge", "drwrap"])
    assert e.value.code == 2
    with pytest.raises(SystemExit):
        bench.main(["--bridge", "drwrap", "--settings", '{"bridge": "autograd"}'])

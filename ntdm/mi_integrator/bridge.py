"""The torch <-> Dr.Jit bridge: differentiable renders of camera-frame vertices.

Two entry points, both differentiable in ``verts_cam`` [V, 3], ``rotations`` [b, 3, 3] (the
camera-frame bin rotations, which carry the pose's effect on the view-bin coefficients) and the
view-bin ``temperature`` (a one-element tensor; attached in Dr.Jit only when it requires grad):

- :func:`similarity_image`: the fused scalar integrand and the coverage [H, W, 2];
- :func:`feature_image`: the feature image and the coverage [H, W, C + 1].

Data crosses between torch and Dr.Jit through DLPack (``mi.Float(tensor)``, ``array.torch()``),
never through numpy, so a CUDA tensor stays on the GPU with ``cuda_ad_rgb`` and the outputs are
on the caller's device; a tensor on the other device than the variant's raises
``ntdm.variant.DeviceMismatchError`` (:func:`to_float`).

When an input needs a gradient, the forward pass gives the scene AD-enabled copies of the inputs
(so the mesh is a silhouette shape and its normals are attached). The feature image renders
without an AD graph, and its backward pass is one attached Dr.Jit pass (:func:`_attached_vjp`)
whose per-pixel weights are the incoming gradient, traversed at once: the exact vertex gradient
of the rendered estimate (interior and silhouette terms, every channel) from one scalar channel,
by linearity of the pixel average. The similarity's forward pass renders that attached pass
itself (``attached_forward``, one render per hypothesis instead of two): its backward traverses
the graph with the incoming gradient as weights, the same gradient by the same linearity. The
scene is shared between calls, and a Dr.Jit graph traversed after the mesh was given other
vertices (e.g. the next hypothesis of a batch) returned zero gradients: the backward pass
therefore reuses the forward's scene state (BVH, normals) only while the scene still holds that
forward's vertices (``MeshScene.state``), and otherwise sets them again.

Two bridges run these passes (``bridge=``, :data:`BRIDGES`), with the same numbers:
``"autograd"`` (the default), two hand-written ``torch.autograd.Function`` subclasses; ``"drwrap"``,
``dr.wrap(source="torch", target="drjit")`` around two ``dr.CustomOp`` subclasses whose derivative is the
same one-pass backward, so that Dr.Jit's own interop hands tensors (device, stream) between the
two frameworks. docs/decisions/101-drwrap-bridge.md has the timings and the choice.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import Tensor

from ntdm.mi_integrator.integrator import NTDMFeatureIntegrator, PixelWeights, Shading, stored_channels
from ntdm.mi_integrator.scene import MeshScene, dr, mi, to_float
from ntdm.threads import set_threads
from ntdm.variant import check_device

TEXEL_DTYPES = ("float16", "float32")
FLOAT16_MAX = 65504.0  # the largest finite float16


@dataclass
class RenderJob:
    """Everything of one render except the differentiable tensors."""

    integrator: NTDMFeatureIntegrator
    scene: MeshScene
    shading: Shading  # rotations/normals (and an attached temperature) are filled in per pass
    background: Tensor  # [C]
    seed: int
    spp: int
    sppp: float
    focal: float
    principal: tuple[float, float]
    gbuffer: dict | None = None  # filled by the forward passes: the pixel-centre G-buffer, same vertices

    def activate(self, verts_flat) -> None:
        """Give the (shared) scene this job's intrinsics and vertices."""
        self.scene.set_intrinsics(self.focal, self.principal)
        self.scene.set_vertices(verts_flat)


def render_torch_threads() -> int | None:
    """The torch intra-op threads for torch work between Dr.Jit kernels: one on the CPU
    (``llvm``: Dr.Jit's spinning workers hold the cores; see ntdm.threads),
    None (leave them) on a GPU. The verbs and the backward passes run their torch ops under it."""
    return 1 if mi.variant().startswith("llvm") else None


def _torch(x, shape) -> Tensor:
    """A Dr.Jit array or tensor -> torch tensor of ``shape`` on the variant's device (DLPack, no copy)."""
    return x.torch().reshape(shape)


def pad_channels(t: Tensor) -> Tensor:
    """``t`` [..., C] with zero channels appended up to ``stored_channels(C)`` (the integrator's
    channel loops run whole packets; a zero channel adds nothing to a dot product)."""
    C = t.shape[-1]
    pad = stored_channels(C) - C
    return t if pad == 0 else torch.cat([t, t.new_zeros(*t.shape[:-1], pad)], -1)


def texels(texture: Tensor, dtype: str = "float16"):
    """The texture [b, q, q, C] as the integrator's flat, channel-padded texels: ``mi.Float16``
    for ``dtype="float16"`` when every value fits float16's range (else, and for ``"float32"``,
    ``mi.Float``). Rounding to float16 moves each texel by at most 2^-11 of its value (2^-25
    absolute below 2^-14), so a rendered feature by at most that fraction of ``sum_j a_j |Theta_j|``."""
    if dtype not in TEXEL_DTYPES:
        raise ValueError(f"texel dtype: expected one of {TEXEL_DTYPES}, got {dtype!r}")
    check_device(texture, "texture")
    t = pad_channels(texture.detach())
    if dtype == "float16" and t.numel() and float(t.abs().max()) <= FLOAT16_MAX:
        return mi.Float16(t.to(torch.float16).contiguous().reshape(-1))
    return to_float(t, "texture")


def pixel_weights(weights: Tensor, offset: Tensor, gain: Tensor, use_max: bool, margin: float = 0.0) -> PixelWeights:
    """Torch [H, W, C], [H, W], [H, W] -> the integrator's flat per-pixel inputs (``weights``
    channel-padded like the texels); ``margin``: see :class:`PixelWeights`."""
    return PixelWeights(to_float(pad_channels(weights.detach()), "weights"), to_float(offset, "offset"),
                        to_float(gain, "gain"), bool(use_max), float(margin))


@dataclass
class _Inputs:
    """The Dr.Jit copies of one forward pass's differentiable inputs and the scene state they set."""

    verts: "mi.Float"
    rotations: "mi.Float"
    temperature: "mi.Float"
    state: int
    attached: bool
    temperature_grad: bool  # the temperature is attached too (it requires grad in torch)


def _flat(x, name: str) -> "mi.Float":
    """A torch tensor (:func:`to_float`, device-checked) or a Dr.Jit tensor (the ``dr.wrap``
    bridge's inputs) -> a flat, detached ``mi.Float`` of its own AD variable."""
    return to_float(x, name) if isinstance(x, Tensor) else mi.Float(dr.detach(x.array))


def _setup(job: RenderJob, verts_cam, rotations, attach: bool, temperature_grad: bool = False,
           normals_cam: Tensor | None = None) -> _Inputs:
    """Give the scene ``verts_cam`` and the shading ``rotations`` (torch or Dr.Jit tensors);
    AD-enabled when ``attach`` (the mesh is then a silhouette shape with attached normals, ready
    for :func:`_attached_vjp`), the shading's temperature too when ``temperature_grad``.
    ``normals_cam`` [V, 3] (detached passes only) replaces the mesh's smooth normals."""
    v, r = _flat(verts_cam, "verts"), _flat(rotations, "rotations")
    t = job.shading.temperature
    if attach:
        dr.enable_grad(v, r)
        if temperature_grad:
            t = mi.Float(dr.detach(t))
            dr.enable_grad(t)
    job.activate(v)
    normals = job.scene.vertex_normals if normals_cam is None else to_float(normals_cam, "normals")
    job.integrator.shading = replace(job.shading, rotations=r, temperature=t, normals=normals)
    return _Inputs(v, r, t, job.scene.state, attach, attach and temperature_grad)


# Gradients leave the Dr.Jit passes flat, as (verts, rotations, temperature or None); each bridge
# shapes them for its side (_torch_grads, _WrapOp._set_grads).
FlatGrads = tuple


def _attached_vjp(job: RenderJob, inputs: _Inputs, pw: PixelWeights, g_cover: Tensor,
                  dots: list | None = None) -> FlatGrads:
    """Gradients w.r.t. (verts, rotations, temperature; the last None unless attached) of
    ``sum(channel 0) + sum(g_cover * coverage)`` of the attached fused integrand
    (:meth:`NTDMFeatureIntegrator.render_weighted`).

    Reuses the scene as the forward pass left it when it still holds those vertices; else (another
    render came in between, or a graph was traversed already) sets them again. ``dots`` are the
    texel dot products of a detached pass over the same samples and weights.
    """
    if not inputs.attached or job.scene.state != inputs.state:
        fresh = [mi.Float(dr.detach(x)) for x in (inputs.verts, inputs.rotations, inputs.temperature)]
        dr.enable_grad(*(fresh if inputs.temperature_grad else fresh[:2]))
        inputs = _Inputs(*fresh, 0, True, inputs.temperature_grad)
        job.activate(inputs.verts)
    job.scene.state_consumed()  # the traversal below frees this state's graph
    job.integrator.shading = replace(job.shading, rotations=inputs.rotations, temperature=inputs.temperature,
                                     normals=job.scene.vertex_normals)
    img = job.integrator.render_weighted(job.scene.scene, job.scene.sensor, pw, job.seed, job.spp, job.sppp, dots)[0]
    return _backward(img, inputs, torch.ones_like(g_cover), g_cover)


def _backward(img, inputs: _Inputs, g_value: Tensor, g_cover: Tensor) -> FlatGrads:
    """Traverse the attached image [H, W, 2] of :meth:`render_weighted` with per-pixel weights
    (``g_value``, ``g_cover``) on its two channels; the inputs' gradients, flat."""
    # d/dtheta sum(img * G) with G = (g_value, g_cover) per pixel: one traversal, no reduction kernel.
    G = torch.stack([g_value, g_cover], -1).reshape(-1)
    dr.backward_from(img.array * to_float(G, "grad_output"))
    g_t = dr.grad(inputs.temperature) if inputs.temperature_grad else None
    return dr.grad(inputs.verts), dr.grad(inputs.rotations), g_t


# ---- The two verbs' passes, shared by both bridges ----
# ``ctx`` keeps what a forward pass leaves for its backward: torch's autograd context (bridge
# "autograd") or the Dr.Jit custom operation (bridge "drwrap").

def _feature_forward(ctx, job: RenderJob, verts_cam, rotations, needs: tuple[bool, bool, bool]) -> "mi.TensorXf":
    """The feature image [H, W, C + 1], rendered without an AD graph; sets ``job.gbuffer``."""
    ctx.inputs = _setup(job, verts_cam, rotations, any(needs), needs[2])
    with dr.suspend_grad():
        img = job.integrator.render_features(job.scene.scene, job.scene.sensor, job.seed, job.spp)
        job.gbuffer = _gbuffer(job)
    ctx.job = job
    return img


def _feature_backward(ctx, grad: Tensor) -> FlatGrads:
    """The one attached pass whose pixel weights are the incoming gradient [H, W, C + 1]."""
    job: RenderJob = ctx.job
    with set_threads(torch=render_torch_threads()):
        C = grad.shape[-1] - 1
        g_feat, g_mask = grad[..., :C].float(), grad[..., C].float()
        # Off the object the feature is the background vector: its weighted value is g . beta.
        pw = pixel_weights(g_feat, g_feat @ job.background.float(), torch.ones_like(g_mask), use_max=False)
        return _attached_vjp(job, ctx.inputs, pw, g_mask)


def _similarity_forward(ctx, job: RenderJob, verts_cam, rotations, pw: PixelWeights, gain: Tensor,
                        needs: tuple[bool, bool, bool], foreground: bool, attached_forward: bool) -> "mi.TensorXf":
    """The similarity image [H, W, 2] (detached); sets ``job.gbuffer``."""
    ctx.inputs = _setup(job, verts_cam, rotations, any(needs), needs[2])
    # When a gradient will be asked for, render the attached pass (interior and silhouette)
    # now and keep its graph, so the backward pass is one traversal instead of a second render;
    # else the detached interior pass (the silhouette term has no value, only a derivative).
    # A Dr.Jit custom operation evaluates with AD suspended: the attached pass resumes it.
    keep = ctx.inputs.attached and attached_forward
    with dr.resume_grad(when=keep), dr.suspend_grad(when=not keep):
        img, dots = job.integrator.render_weighted(job.scene.scene, job.scene.sensor, pw, job.seed, job.spp,
                                                   job.sppp if keep else 0)
    ctx.graph = (img, job.scene.state) if keep else None
    with dr.suspend_grad():
        job.gbuffer = {"foreground": _foreground(job, pw)} if foreground else None
    ctx.job, ctx.pw, ctx.dots, ctx.gain = job, pw, dots, gain
    return dr.detach(img)


def _similarity_backward(ctx, grad: Tensor) -> FlatGrads:
    """Traverse the forward's graph with the incoming gradient [H, W, 2] as pixel weights, or
    render the attached pass again when the scene no longer holds the forward's vertices."""
    job: RenderJob = ctx.job
    graph, ctx.graph = ctx.graph, None
    with set_threads(torch=render_torch_threads()):
        if graph is not None and job.scene.state == graph[1]:
            # The scene still holds this forward's vertices and its graph is unused: traverse it.
            # Its value channel carries the forward's gain, so the incoming gradient weights it.
            job.scene.state_consumed()
            return _backward(graph[0], ctx.inputs, grad[..., 0].float(), grad[..., 1].float())
        # Same samples, vertices and weights as the forward pass: its texel dot products still hold.
        pw = replace(ctx.pw, gain=to_float(ctx.gain * grad[..., 0].float(), "grad_output"))
        return _attached_vjp(job, ctx.inputs, pw, grad[..., 1].float(), ctx.dots)


# ---- Bridge "autograd": hand-written torch.autograd.Functions over DLPack ----

def _needs(ctx) -> tuple[bool, bool, bool]:
    return tuple(bool(x) for x in ctx.needs_input_grad[:3])


def _like(*tensors: Tensor) -> tuple[Tensor, ...]:
    """Storage-free stand-ins with each tensor's shape, dtype and device (for its gradient)."""
    return tuple(torch.empty((), dtype=t.dtype, device=t.device).expand(t.shape) for t in tensors)


def _torch_grads(grads: FlatGrads, like: tuple[Tensor, ...]) -> tuple:
    """Flat Dr.Jit gradients -> torch tensors shaped, typed and placed as ``like``."""
    return tuple(None if g is None else g.torch().reshape(t.shape).to(t) for g, t in zip(grads, like))


class _FeatureImage(torch.autograd.Function):
    @staticmethod
    def forward(ctx, verts_cam: Tensor, rotations: Tensor, temperature: Tensor, job: RenderJob) -> Tensor:
        img = _feature_forward(ctx, job, verts_cam, rotations, _needs(ctx))
        ctx.like = _like(verts_cam, rotations, temperature)
        return _torch(img, tuple(img.shape))

    @staticmethod
    def backward(ctx, grad: Tensor):
        return (*_torch_grads(_feature_backward(ctx, grad), ctx.like), None)


class _SimilarityImage(torch.autograd.Function):
    @staticmethod
    def forward(ctx, verts_cam: Tensor, rotations: Tensor, temperature: Tensor, job: RenderJob, pw: PixelWeights,
                gain: Tensor, foreground: bool, attached_forward: bool) -> Tensor:
        img = _similarity_forward(ctx, job, verts_cam, rotations, pw, gain, _needs(ctx), foreground,
                                  attached_forward)
        ctx.like = _like(verts_cam, rotations, temperature)
        return _torch(img, tuple(img.shape))

    @staticmethod
    def backward(ctx, grad: Tensor):
        return (*_torch_grads(_similarity_backward(ctx, grad), ctx.like), *(None,) * 5)


# ---- Bridge "drwrap": dr.wrap around Dr.Jit custom operations ----
# dr.wrap converts the torch tensors among the arguments to Dr.Jit tensors (DLPack; AD enabled on
# those that require grad), runs the function, converts its result back and stitches it into
# torch's graph; torch's backward calls Dr.Jit's, which reaches the custom operation's own
# derivative: the one-pass backward of the hand-written Functions, on the same passes.

class _Held:
    """A Python object handed through dr.wrap and dr.custom as it is: both treat a dataclass
    (RenderJob, PixelWeights) as a tree and pass on a copy with detached fields, and the verbs must
    see the caller's job (they leave its G-buffer there)."""

    __slots__ = ("value",)

    def __init__(self, value):
        self.value = value


class _WrapOp(dr.CustomOp):
    """What both operations share: the inputs' shapes, the gradients handed back to Dr.Jit."""

    INPUTS = ("verts", "rotations", "temperature")  # eval's argument names, as set_grad_in knows them

    def _remember(self, *inputs) -> None:
        self.shapes = tuple(tuple(x.shape) for x in inputs)

    def _set_grads(self, grads: FlatGrads) -> None:
        for name, g, shape in zip(self.INPUTS, grads, self.shapes):
            if g is not None:
                self.set_grad_in(name, mi.TensorXf(g, shape))

    def forward(self):
        raise NotImplementedError("the renderer bridge has reverse-mode derivatives only")


class _FeatureOp(_WrapOp):
    def eval(self, job: _Held, verts, rotations, temperature, needs):
        self._remember(verts, rotations, temperature)
        return _feature_forward(self, job.value, verts, rotations, needs)

    def backward(self):
        self._set_grads(_feature_backward(self, self.grad_out().torch()))

    def name(self) -> str:
        return "ntdm.feature_image"


class _SimilarityOp(_WrapOp):
    def eval(self, job: _Held, verts, rotations, temperature, pw: _Held, gain, needs, foreground, attached_forward):
        self._remember(verts, rotations, temperature)
        return _similarity_forward(self, job.value, verts, rotations, pw.value, gain.torch(), needs, foreground,
                                   attached_forward)

    def backward(self):
        self._set_grads(_similarity_backward(self, self.grad_out().torch()))

    def name(self) -> str:
        return "ntdm.similarity_image"


@dr.wrap(source="torch", target="drjit")
def _feature_image_dr(job, verts, rotations, temperature, needs):
    return dr.custom(_FeatureOp, job, verts, rotations, temperature, needs)


@dr.wrap(source="torch", target="drjit")
def _similarity_image_dr(job, verts, rotations, temperature, pw, gain, needs, foreground, attached_forward):
    return dr.custom(_SimilarityOp, job, verts, rotations, temperature, pw, gain, needs, foreground,
                     attached_forward)


def _wrap_inputs(verts_cam: Tensor, rotations: Tensor, temperature: Tensor) -> tuple[Tensor, tuple[bool, ...]]:
    """The temperature on the vertices' device (dr.wrap imports every tensor argument: a CPU one
    would become an LLVM array beside CUDA ones) and which inputs need a gradient."""
    check_device(verts_cam, "verts")
    check_device(rotations, "rotations")
    needs = tuple(torch.is_grad_enabled() and t.requires_grad for t in (verts_cam, rotations, temperature))
    return temperature.to(verts_cam.device), needs


# ---- Choosing a bridge ----

BRIDGES = ("autograd", "drwrap")  # docs/decisions/101-drwrap-bridge.md: the default and why
DEFAULT_BRIDGE = "autograd"


def check_bridge(bridge: str) -> str:
    """``bridge`` when it names one of :data:`BRIDGES`, else ValueError."""
    if bridge not in BRIDGES:
        raise ValueError(f"bridge: expected one of {BRIDGES}, got {bridge!r}")
    return bridge


def similarity_image(job: RenderJob, verts_cam: Tensor, rotations: Tensor, temperature: Tensor, weights: Tensor,
                     offset: Tensor, gain: Tensor, use_max: bool, pw: PixelWeights | None = None,
                     foreground: bool = True, attached_forward: bool = True, bridge: str = DEFAULT_BRIDGE) -> Tensor:
    """``g max(w.F', c)`` (or ``g w.F'``) on the object, ``g c`` off it, and the coverage: [H, W, 2]
    pixel averages, differentiable in ``verts_cam``, ``rotations`` and ``temperature`` (whose
    Dr.Jit copy is ``job.shading.temperature``).

    weights [H, W, C], offset [H, W], gain [H, W] (torch, constants). ``foreground``: also set
    ``job.gbuffer = {"foreground": ...}``, the decision ``hit & (w.F' > c)`` at the pixel centres
    (one pixel-centre pass, none of the G-buffer's other attributes), else ``job.gbuffer = None``.
    ``pw``: the same inputs already converted by :func:`pixel_weights` (e.g. cached for a feature
    map).

    ``attached_forward`` (when an input requires grad): render the attached pass in the forward
    and traverse its graph in the backward, which is right when nothing renders into this job's
    scene in between (the graph is then unusable: the backward renders again, correctly but with
    the forward's silhouette pass wasted). False renders the attached pass in the backward only,
    right for a batch whose hypotheses are rendered one after the other before one backward.

    ``bridge``: how the render meets torch's autograd, one of :data:`BRIDGES` (the same passes
    and numbers either way).
    """
    pw = pixel_weights(weights, offset, gain, use_max) if pw is None else pw
    gain = gain.detach().float()
    if check_bridge(bridge) == "drwrap":
        temperature, needs = _wrap_inputs(verts_cam, rotations, temperature)
        return _similarity_image_dr(_Held(job), verts_cam, rotations, temperature, _Held(pw), gain, needs,
                                    bool(foreground), bool(attached_forward))
    return _SimilarityImage.apply(verts_cam, rotations, temperature, job, pw, gain, bool(foreground),
                                  bool(attached_forward))


def feature_image(job: RenderJob, verts_cam: Tensor, rotations: Tensor, temperature: Tensor,
                  bridge: str = DEFAULT_BRIDGE) -> Tensor:
    """Pixel-averaged features and coverage [H, W, C + 1], differentiable in the three tensors (as
    :func:`similarity_image`); also sets ``job.gbuffer``. ``bridge``: as :func:`similarity_image`."""
    if check_bridge(bridge) == "drwrap":
        temperature, needs = _wrap_inputs(verts_cam, rotations, temperature)
        return _feature_image_dr(_Held(job), verts_cam, rotations, temperature, needs)
    return _FeatureImage.apply(verts_cam, rotations, temperature, job)


def gbuffer_arrays(job: RenderJob, verts_cam: Tensor, rotations: Tensor, pw: PixelWeights | None = None,
                   normals_cam: Tensor | None = None) -> dict:
    """Pixel-centre G-buffer as torch tensors (camera-frame normals), no gradients; shaded with
    ``normals_cam`` [V, 3] when given, else with the mesh's smooth normals."""
    _setup(job, verts_cam.detach(), rotations.detach(), attach=False,
           normals_cam=None if normals_cam is None else normals_cam.detach())
    return _gbuffer(job, pw)


def _foreground(job: RenderJob, pw: PixelWeights) -> Tensor:
    """The pixel-centre foreground decision [H, W] of the scene as it is (bool)."""
    fg = job.integrator.render_foreground(job.scene.scene, job.scene.sensor, pw)
    return _torch(fg, (job.scene.height, job.scene.width))


def _gbuffer(job: RenderJob, pw: PixelWeights | None = None) -> dict:
    """G-buffer of the scene as it is (see :func:`gbuffer_arrays`)."""
    out = job.integrator.render_gbuffer(job.scene.scene, job.scene.sensor, pw)
    H, W = job.scene.height, job.scene.width
    # Vector arrays convert as [components, H*W] (structure of arrays).
    res = {
        "hit": _torch(out["hit"], (H, W)),
        "uv": _torch(out["uv"], (2, H, W)).permute(1, 2, 0),
        "normal": _torch(out["normal"], (3, H, W)).permute(1, 2, 0),
        "depth": _torch(out["depth"], (H, W)),
        "face": _torch(out["face"], (H, W)).long(),
    }
    if "foreground" in out:
        res["foreground"] = _torch(out["foreground"], (H, W))
    return res

"""The renderer contract: what every backend takes and returns, and the machinery they share.

``make_renderer(backend, height, width, settings=None, **settings_fields)`` builds a backend
(:func:`backends`: "mitsuba", the default of the commands, and "raster") with three verbs, all
torch-in / torch-out and differentiable in the vertex positions (and so in anything upstream:
pose, shape latent, scale):

- ``render(verts, faces, template, texture, camera, background=None) -> RenderOutput``: the
  feature image ``F`` of the textured mesh composited over the background vector, its coverage
  ``alpha`` (amodal mask) and a G-buffer;
- ``similarity(verts, faces, template, texture, camera, feature_map, background, mode="max",
  margin=0) -> SimilarityOutput``: the per-pixel render-and-compare score of the paper's
  reconstruction loss, ``alpha * max(f.F_obj, f.beta - margin) + (1 - alpha) * f.beta``
  (``mode="plain"``: ``f.F_obj`` for the max) with ``F_obj`` the object's feature, the foreground
  ``hit & (f.F_obj > f.beta - margin)`` and the loss ``1 - mean(score)``; ``margin`` >= 0 is what
  a covered pixel that the background explains better costs (0: the paper's Eq. 6);
- ``gbuffer(verts, faces, template, camera) -> GBuffer``: uv, normal, depth, face and hit mask
  at the pixel centres (no gradients), for training and the masks.

Inputs (object frame; docs/conventions.md has the camera, frame and texture conventions)::

    verts    [V, 3] or [B, V, 3] float32 vertex positions
    faces    [F, 3] int64 (int32 is accepted and converted), counter-clockwise seen from outside;
             a closed mesh (the raster setting ``closed=False`` lifts that) without repeated
             indices or zero-area faces
    template [V, 3] template positions whose polar (u, v) is computed per sample (seam-free,
             ntdm.shading.polar_uv; a deformable mesh's ``template``); or [V, 2] per-vertex
             texture coordinates in [0, 1], interpolated linearly
    texture  [b, q, q, C] neural texture, b view bins (ntdm.shading)
    camera   ntdm.camera.Camera, batch shape [] or [B]; its centre outside the vertices' bounding box
    feature_map [C, H, W] unit image features; background [C] the background vector beta

Outputs gain a leading batch dimension B when verts or camera are batched.

Optional capabilities (:class:`BackendRenderer` gives each a no-op default, so a caller uses them
on any backend): ``reseed(seed)`` and ``restart_samples()`` (the sample sequence of a backend
that samples), ``common_samples()`` (a context in which every call draws the same samples),
``loop_threads()`` (a render loop's torch threads, :attr:`BackendRenderer.torch_threads`) and
the class method ``render_threads(n)`` (the backend's own thread pool: Dr.Jit's for Mitsuba).
Thread counts themselves are set in one place, :class:`ntdm.threads.set_threads`.

**Adding a backend** is one new file and one line in the registry (:mod:`ntdm.renderer.registry`,
or a call of :func:`register_backend`): a subclass of :class:`BackendRenderer` that names itself
(``backend``), declares its settings (a :class:`BackendSettings` dataclass whose fields carry their
checks, ``ntdm.settings.setting``) and implements ``render``. ``similarity`` then comes from the
default composition (:func:`compose_similarity`) and ``gbuffer`` from ``render``; a backend
overrides them with fused passes where it has them (both built-in backends do). The base class
gives the shared checks (:meth:`BackendRenderer.check_inputs`, :mod:`ntdm.renderer.checks`) and
the batching helpers (:func:`split_batch`, :func:`join_batch`, :mod:`ntdm.renderer.batching`).

Modules: ``contract`` (types, the Protocol, the base class, the default similarity), ``registry``,
``settings``, ``checks``, ``batching``, ``memo`` (the one cache keyed by tensor identity).
"""
from ntdm.renderer.batching import batch_size, join_batch, split_batch, unbatch
from ntdm.renderer.checks import check_mesh, check_mode, check_texture, render_background
from ntdm.renderer.contract import (
    BackendRenderer,
    GBuffer,
    Renderer,
    RenderOutput,
    SimilarityOutput,
    compose_similarity,
)
from ntdm.renderer.memo import TensorCache, TensorStamp
from ntdm.renderer.registry import backend_class, backends, make_renderer, register_backend
from ntdm.renderer.settings import BackendSettings

__all__ = [
    "BackendRenderer",
    "BackendSettings",
    "GBuffer",
    "RenderOutput",
    "Renderer",
    "SimilarityOutput",
    "TensorCache",
    "TensorStamp",
    "backend_class",
    "backends",
    "batch_size",
    "check_mesh",
    "check_mode",
    "check_texture",
    "compose_similarity",
    "join_batch",
    "make_renderer",
    "register_backend",
    "render_background",
    "split_batch",
    "unbatch",
]

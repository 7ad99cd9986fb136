"""``MitsubaRenderer``: the ntdm.renderer interface on the ``ntdm_features`` integrator.

Frames: vertices come in the object frame; each render moves them into the camera frame with
``Camera.to_view`` in torch (so pose gradients flow through torch autograd) and renders them with
a sensor fixed at the origin. The view-bin rotations ``R_b`` are object-frame quantities; in the
camera frame they become ``R R_b R^T`` (also built in torch, so the bins' dependence on the pose
is differentiated too). Outputs follow ntdm.renderer: ``normal`` in the object frame, ``depth``
along the viewing axis, ``uv`` the polar (or given) texture coordinates.

Derivatives reach ``verts`` and the camera's angles and distance; the texture, the feature map and
the background are constants for this backend (train textures from the G-buffer).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import Tensor

from ntdm.camera import Camera
from ntdm.mi_integrator import bridge
from ntdm.mi_integrator.integrator import NTDMFeatureIntegrator, Shading
from ntdm.mi_integrator.scene import MeshScene, canonical_camera_scene, mi, to_float
from ntdm.raster.renderer import vertex_normals
from ntdm.renderer import (GBuffer, RenderOutput, SimilarityOutput, batch_size, check_background, check_camera,
                           check_feature_map, check_mesh, check_texture)
from ntdm.textures import TEMPERATURE, bin_rotations
from ntdm.variant import check_device

MODES = ("max", "plain")


@dataclass(frozen=True)
class MitsubaSettings:
    """Settings of the Mitsuba backend.

    spp: interior samples per pixel (the pixel average and its continuous derivative);
    sppp: primarily visible silhouette samples per pixel (0 drops the silhouette term, which makes
    the gradients wrong: for tests and ablations only); temperature: the view-bin softmax T;
    seed: the first seed; vary_seed: a new seed per call (independent noise for optimisation),
    else every call reuses ``seed`` (common random numbers, e.g. for finite differences).
    """

    spp: int = 4
    sppp: int = 1
    temperature: float = TEMPERATURE
    seed: int = 0
    vary_seed: bool = True

    def __post_init__(self):
        if int(self.spp) < 1:
            raise ValueError(f"MitsubaSettings.spp: expected >= 1, got {self.spp}")
        if int(self.sppp) < 0:
            raise ValueError(f"MitsubaSettings.sppp: expected >= 0, got {self.sppp}")
        if not float(self.temperature) > 0:
            raise ValueError(f"MitsubaSettings.temperature: expected > 0, got {self.temperature}")


class MitsubaRenderer:
    """Renderer protocol of ntdm.renderer on Mitsuba 3 (``make_renderer("mitsuba", H, W, **settings)``)."""

    backend = "mitsuba"

    def __init__(self, height: int, width: int, **settings):
        known = set(MitsubaSettings.__dataclass_fields__)
        unknown = set(settings) - known
        if unknown:
            raise ValueError(f"MitsubaRenderer: unknown settings {sorted(unknown)}; expected some of {sorted(known)}")
        self.height, self.width = int(height), int(width)
        self.settings = MitsubaSettings(**settings)
        self.integrator = NTDMFeatureIntegrator(mi.Properties())
        self.integrator.temperature = float(self.settings.temperature)
        self._scene: MeshScene | None = None
        self._texture_key = None
        self._texels: mi.Float | None = None
        self._pw_key = None
        self._pw = None
        self._calls = 0
        self._seed0 = int(self.settings.seed)

    def __repr__(self) -> str:
        return f"MitsubaRenderer({self.height}x{self.width}, {asdict(self.settings)})"

    # ---- Per-call preparation ----

    def reseed(self, seed: int) -> None:
        """Start the sample sequence anew from ``seed``: the next calls draw the samples a new
        renderer with ``seed=seed`` would (so a result does not depend on what this renderer
        rendered before, e.g. other images of a resumed batch run)."""
        self._seed0 = int(seed)
        self._calls = 0

    def _next_seed(self) -> int:
        seed = self._seed0 + (self._calls if self.settings.vary_seed else 0)
        self._calls += 1
        return int(seed) & 0x7FFFFFFF

    def _scene_for(self, verts_cam: Tensor, faces: Tensor, camera: Camera) -> MeshScene:
        principal = tuple(float(x) for x in camera.principal.detach().cpu().reshape(2))
        check_device(verts_cam, "verts")
        check_device(faces, "faces")
        if self._scene is None or not self._scene.same_topology(verts_cam.shape[0], faces):
            self._scene = canonical_camera_scene(verts_cam, faces, self.height, self.width, camera.focal, principal)
        else:
            self._scene.set_intrinsics(camera.focal, principal)
        return self._scene

    @staticmethod
    def _texture_id(texture: Tensor) -> tuple:
        return (texture.data_ptr(), tuple(texture.shape), texture._version, texture.dtype)

    def _check_texture(self, texture: Tensor, n_channels: int | None = None) -> None:
        """ntdm.renderer.check_texture, once per texture version: its finiteness scan of a
        paper-size texture (58 M values) costs more than a render."""
        if isinstance(texture, Tensor) and self._texture_id(texture) == self._texture_key:
            if n_channels is not None and texture.shape[-1] != n_channels:
                check_texture(texture, n_channels)
            return
        check_texture(texture, n_channels)

    def _texels_for(self, texture: Tensor) -> mi.Float:
        # Converting a paper-size texture (7*256*256*128 floats) costs ~0.1 s: do it once per version.
        key = self._texture_id(texture)
        if key != self._texture_key:
            self._texels = to_float(texture, "texture")
            self._texture_key = key
        return self._texels

    def _pixel_weights(self, feature_map: Tensor, background: Tensor, use_max: bool):
        """(f [H, W, C], offset f.beta [H, W], gain [H, W], their PixelWeights), converted once per
        version of the feature map and background: a search renders one image many times."""
        key = (self._texture_id(feature_map), self._texture_id(background), bool(use_max))
        if key != self._pw_key:
            f = feature_map.detach().float().permute(1, 2, 0)  # [H, W, C]
            offset = f @ background.detach().float()
            gain = torch.ones_like(offset)
            self._pw = (f, offset, gain, bridge.pixel_weights(f, offset, gain, use_max))
            self._pw_key = key
        return self._pw

    def _job(self, verts_cam: Tensor, faces: Tensor, uv: Tensor, texture: Tensor, camera: Camera,
             background: Tensor, cache_texture: bool = True) -> bridge.RenderJob:
        scene = self._scene_for(verts_cam, faces, camera)
        b, q, _, C = texture.shape
        shading = Shading(
            texels=self._texels_for(texture) if cache_texture else to_float(texture, "texture"),
            n_bins=int(b), size=int(q), channels=int(C),
            rotations=mi.Float(0.0), temperature=float(self.settings.temperature),
            background=to_float(background, "background"), surface=to_float(uv, "uv"), surface_dim=int(uv.shape[1]),
            faces=scene.faces, normals=mi.Float(0.0),
        )
        principal = tuple(float(x) for x in camera.principal.detach().cpu().reshape(2))
        return bridge.RenderJob(self.integrator, scene, shading, background.detach().float(), self._next_seed(),
                                int(self.settings.spp), int(self.settings.sppp), float(camera.focal), principal)

    @staticmethod
    def _camera_frame(verts: Tensor, camera: Camera, n_bins: int) -> tuple[Tensor, Tensor, Tensor]:
        """(camera-frame verts [V, 3], camera-frame bin rotations [b, 3, 3], R [3, 3])."""
        R = camera.rotation().to(verts.dtype)
        Rb = bin_rotations(n_bins).to(verts)
        return camera.to_view(verts), R @ Rb @ R.transpose(-1, -2), R

    def _items(self, verts: Tensor, camera: Camera) -> tuple[list, bool]:
        """([(verts [V, 3], camera []) per batch element], whether the call is batched)."""
        B = batch_size(verts, camera)
        check_camera(camera, self.height, self.width, B, verts)
        items = []
        for i in range(B or 1):
            v = verts[i if verts.shape[0] > 1 else 0] if verts.dim() == 3 else verts
            cam = camera.index(i) if len(camera.batch_shape) == 1 else camera
            items.append((v, cam))
        return items, B is not None

    @staticmethod
    def _stack(items: list, batched: bool) -> list:
        if batched:
            return [torch.stack(x) for x in zip(*items)]
        return list(items[0])

    @staticmethod
    def _gbuffer_object_frame(g: dict, R: Tensor):
        normal = g["normal"] @ R.detach().float()  # n_obj = R^T n_cam, row vectors
        return g["uv"], normal, g["depth"], g["face"], g["hit"]

    # ---- The three verbs ----

    def render(self, verts: Tensor, faces: Tensor, uv: Tensor, texture: Tensor, camera: Camera,
               background: Tensor | None = None) -> RenderOutput:
        """Feature image [C, H, W] (``background`` off the object, default 0), coverage and G-buffer."""
        check_mesh(verts, faces, uv)
        self._check_texture(texture)
        C = texture.shape[-1]
        if background is None:
            background = torch.zeros(C, device=verts.device)
        if not isinstance(background, Tensor) or tuple(background.shape) != (C,):
            raise ValueError(f"background: expected shape [{C}] to match the texture, got "
                             f"{getattr(background, 'shape', type(background))}")
        check_background(background, C)
        items = []
        elements, batched = self._items(verts, camera)
        for v, cam in elements:
            v_cam, rot, R = self._camera_frame(v, cam, texture.shape[0])
            job = self._job(v_cam, faces, uv, texture, cam, background)
            img = bridge.feature_image(job, v_cam, rot)
            g_uv, g_n, g_d, g_f, _ = self._gbuffer_object_frame(job.gbuffer, R)
            items.append((img[..., :C].permute(2, 0, 1), img[..., C], g_uv, g_n, g_d, g_f))
        return RenderOutput(*self._stack(items, batched))

    def similarity(self, verts: Tensor, faces: Tensor, uv: Tensor, texture: Tensor, camera: Camera,
                   feature_map: Tensor, background: Tensor, mode: str = "max") -> SimilarityOutput:
        """Per-pixel ``max(f.F', f.beta)`` (or ``f.F'``) on the object, ``f.beta`` off it, pixel-averaged."""
        if mode not in MODES:
            raise ValueError(f"mode: expected one of {MODES}, got {mode!r}")
        check_mesh(verts, faces, uv)
        check_feature_map(feature_map, background, self.height, self.width)
        self._check_texture(texture, feature_map.shape[0])
        check_device(feature_map, "feature_map")
        f, offset, gain, pw = self._pixel_weights(feature_map, background, mode == "max")
        items = []
        elements, batched = self._items(verts, camera)
        for v, cam in elements:
            v_cam, rot, _ = self._camera_frame(v, cam, texture.shape[0])
            job = self._job(v_cam, faces, uv, texture, cam, background)
            out = bridge.similarity_image(job, v_cam, rot, f, offset, gain, use_max=(mode == "max"), pw=pw)
            fg = job.gbuffer["foreground"]
            score = out[..., 0]
            items.append((score, fg, out[..., 1], 1.0 - score.mean()))
        return SimilarityOutput(*self._stack(items, batched))

    def gbuffer(self, verts: Tensor, faces: Tensor, uv: Tensor, camera: Camera) -> GBuffer:
        """Pixel-centre uv, object-frame normal, depth, face and hit (no gradients)."""
        check_mesh(verts, faces, uv)
        dummy = torch.zeros(1, 1, 1, 1, device=verts.device)
        items = []
        elements, batched = self._items(verts, camera)
        with torch.no_grad():
            for v, cam in elements:
                v_cam, rot, R = self._camera_frame(v, cam, 1)
                # Normals summed in torch in a fixed order: Mitsuba recomputes them with atomic
                # additions, whose thread-dependent order changes their last bits between runs
                # (and so a training run's G-buffers); same corner-angle weights.
                n_cam = vertex_normals(v_cam[None], faces)[0]
                # The G-buffer reads no texture: keep the cached one for the next render.
                job = self._job(v_cam, faces, uv, dummy, cam, dummy.reshape(1), cache_texture=False)
                items.append(self._gbuffer_object_frame(bridge.gbuffer_arrays(job, v_cam, rot, normals_cam=n_cam), R))
        return GBuffer(*self._stack(items, batched))

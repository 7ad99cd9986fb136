"""What the ground truth says about an image at feature resolution: its uv fragment and view bins.

For a training image the mesh is the category's deformable mesh at the ground-truth latent
(``one_hot(cad_index)``), the camera the ground-truth pose scaled by the backbone's stride. The
renderer's G-buffer gives the uv fragment (polar uv of the template, ``uv=model.template``), the
hit mask and the smooth shading normal; the view coefficients ``alpha_b`` (ntdm.shading) use the
direction from the surface point to the camera, i.e. minus the pixel's ray direction. Pose and
shape are fixed during training, so every image's view is computed once and cached
(:func:`prepare_views`).

With ``TrainConfig.flip_negatives > 0`` each view also carries what the same pixels see under the
azimuth flip of the pose (a + pi, the same elevation, in-plane angle and distance): the front/back
mirror that render-and-compare confuses with the true pose. Per pixel, the surface point there
(on the unit template sphere), its hit and its view coefficients; the loss turns the texel each
positive's pixel would see under the flip into a hard negative (ntdm.training.loss).
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import NamedTuple

import torch
from torch import Tensor

from ntdm.camera import Camera
from ntdm.shading import bin_rotations, view_coefficients
from ntdm.training.config import TrainConfig
from ntdm.training.sampling import uv_to_sphere


class View(NamedTuple):
    uv: Tensor  # [h, w, 2] polar uv of the first hit (0 off-object)
    hit: Tensor  # [h, w] bool
    alpha: Tensor  # [h, w, b] view-bin coefficients (0 off-object)
    # [h, w, 4 + b] under the azimuth flip of the pose: the unit-sphere point of the surface the
    # pixel sees (3), its hit (1) and view coefficients (b), all 0 where the flip misses; None
    # unless the training uses flip negatives.
    flip: Tensor | None = None


@torch.no_grad()
def surface_view(renderer, model, cad_index: int, camera: Camera, n_bins: int, view_temperature: float,
                 instance_scale: Tensor | None = None, device: torch.device | str | None = None) -> View:
    """G-buffer of ``model`` at the latent of ``cad_index`` seen by ``camera`` (already at feature
    resolution, ``renderer`` of the same size) -> :class:`View`, rendered on ``device`` (default:
    the model's vertices' device) and living there."""
    verts = model(model.one_hot(cad_index), instance_scale)
    dev = verts.device if device is None else torch.device(device)
    camera = camera.to(dev)
    gb = renderer.gbuffer(verts.to(dev), model.faces.to(dev), model.template.to(dev), camera)
    to_camera = -camera.ray_directions().to(gb.normal)  # [h, w, 3], surface -> camera
    alpha = view_coefficients(gb.normal, to_camera, bin_rotations(n_bins), view_temperature)
    alpha = alpha * gb.hit[..., None].to(alpha.dtype)
    return View(gb.uv.float(), gb.hit.bool(), alpha.float())


def flipped_camera(camera: Camera) -> Camera:
    """``camera`` with its azimuth turned by pi: the pose seen from the object's other end."""
    return replace(camera, azimuth=camera.azimuth + math.pi)


def flip_channels(view: View) -> Tensor:
    """The :attr:`View.flip` channels of a view rendered at the flipped pose: [h, w, 4 + b]."""
    hit = view.hit[..., None].to(view.alpha.dtype)
    return torch.cat([uv_to_sphere(view.uv) * hit, hit, view.alpha], -1)


def prepare_views(dataset, shapes: dict, backend: str, config: TrainConfig, progress: bool = False,
                  stride: int | None = None, device: torch.device | str = "cpu",
                  flips: bool | None = None) -> list[View]:
    """The cached :class:`View` of every item of ``dataset`` at ``stride`` (default the config's
    fragment stride), from the ground-truth mesh and pose, rendered on ``device`` (the views
    live there). ``flips`` (default: ``config.flip_negatives > 0``) adds each view's
    :attr:`View.flip`, a second G-buffer at the flipped pose."""
    stride = stride or config.fragment_stride
    flips = config.flip_negatives > 0 if flips is None else flips
    from tqdm import tqdm

    from ntdm.renderer import make_renderer

    renderers: dict[tuple[int, int], object] = {}
    views = []
    for i in tqdm(range(len(dataset)), desc="G-buffers", disable=not progress, leave=False):
        item = dataset[i]
        n_cad = shapes[item["category"]].latent_dim
        if not 1 <= int(item["cad_index"]) <= n_cad:
            where = dataset.annotation_path(i) if hasattr(dataset, "annotation_path") else f"item {i}"
            raise ValueError(f"{where}: field 'cad_index': expected 1..{n_cad} (the CAD models of the "
                             f"'{item['category']}' shape model), got {item['cad_index']}")
        cam = item["camera"].scaled(1.0 / stride)
        key = (cam.height, cam.width)
        if key not in renderers:
            renderers[key] = make_renderer(backend, cam.height, cam.width)
        args = (renderers[key], shapes[item["category"]], item["cad_index"])
        view = surface_view(*args, cam, config.n_bins, config.view_temperature, device=device)
        if flips:
            mirror = surface_view(*args, flipped_camera(cam), config.n_bins, config.view_temperature, device=device)
            view = view._replace(flip=flip_channels(mirror))
        views.append(view)
    return views

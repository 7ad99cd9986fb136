"""Choosing among fits: which start of a category wins (:func:`chosen_start`, on the typed
record of each start's outcome, :class:`StartOutcome`), and the paper's classification rule,
every category scored under one camera (:func:`shared_pose_losses`).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ntdm.camera import Camera
from ntdm.inference.config import InferenceConfig
from ntdm.inference.init_grid import initial_latents
from ntdm.inference.objective import Objective, Target, augment_texture
from ntdm.renderer import Renderer


@dataclass
class StartOutcome:
    """What one fitted start of a category came to (the result JSON's ``starts`` entries)."""

    start: tuple[float, float, float]  # (azimuth, elevation, theta) it started from, radians
    result: tuple[float, float, float, float]  # (azimuth, elevation, theta, distance) it ended at
    loss: float  # final reconstruction loss
    flip: bool  # a flip start (InferenceConfig.flip_start), not one of the search's picks
    chosen: bool = False  # the start whose fit is the category's result


def choose_start(loss: float, flip: bool, best_loss: float, best_flip: bool, flip_margin: float = 0.0) -> bool:
    """Whether a start's final ``loss`` beats the best so far (``best_loss``): lower, with every
    flip start's loss counted ``flip_margin`` higher (InferenceConfig.flip_margin). Ties keep the
    best so far, which was fitted first (the search's own pick comes first)."""
    return loss + flip_margin * flip < best_loss + flip_margin * best_flip


def chosen_start(outcomes: list[StartOutcome], flip_margin: float = 0.0) -> int:
    """Index of the start that wins among ``outcomes`` (in the order fitted): the first, replaced
    by every later one that :func:`choose_start` prefers."""
    best = 0
    for i, o in enumerate(outcomes[1:], 1):
        if choose_start(o.loss, o.flip, outcomes[best].loss, outcomes[best].flip, flip_margin):
            best = i
    return best


def shared_pose_losses(renderer: Renderer, models: dict, textures: dict[str, Tensor], target: Target,
                       camera: Camera, cfg: InferenceConfig) -> dict[str, float]:
    """The paper's classification rule: the reconstruction loss of every category's mesh under
    one camera (the best fit's, at feature-map resolution), {category: loss}.

    Each category's mesh is its own shape model at its average latent and instance scale 1: the
    latent spaces of two categories are not comparable (nor, in general, of one size), so the
    fitted z cannot be shared, and giving every category (the fitted one included) the same
    kind of shape keeps the comparison about the class, not about which class was fitted.
    ``textures`` are the plain [b, q, q, C] textures. The objective's terms are left out, as in
    every reported loss (the size prior would be the same for all: it depends on the camera
    distance and the scale only).
    """
    objective = Objective.from_config(target, cfg)
    dev = camera.principal.device
    out = {}
    with torch.no_grad():
        for c, model in models.items():
            z = initial_latents(model, "average")[0].to(dev)
            verts = model(z, torch.ones(3, device=dev))
            parts = objective(renderer, verts, model.faces, model.template, augment_texture(textures[c]), camera,
                              foreground=False)
            out[c] = float(parts.reconstruction)
    return out

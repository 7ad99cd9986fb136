"""The objective of render-and-compare inference: the reconstruction loss of paper Eq. 6 and the
terms added to it, in one place.

Per-pixel rule. For every pixel i with unit image feature f_i the background model gives a
clutter score ``c_i = f_i . beta_i``; ``beta_i`` is the normalised bank mean (``clutter="mean"``,
NeMo's inference and our default) or the best-matching entry of the unit background bank
(``clutter="max"``). With ``alpha_i`` the fraction of the pixel the projected object covers and
``F'_i`` the rendered feature there, a loss mode (:data:`PIXEL_RULES`) scores a pixel

- ``"max"`` (paper Eq. 6): ``alpha max(f.F', c - m) + (1 - alpha) c``. An object pixel is
  foreground (FG) when the rendered feature matches better, ``f.F' > c - m``, and scores ``f.F'``;
  otherwise it is background (BG) and scores ``c - m``; the pixels off the object score ``c``.
  ``m`` (``InferenceConfig.covered_bg_cost``, 0 in the paper) is what a covered pixel that the
  background explains better costs: with ``m = 0`` covering clutter is free (an object pixel
  never scores below ``c``), so nothing holds a fit back from swelling over background and
  occluders; ``m > 0`` charges the coverage the image features do not support, as a prior
  probability that a pixel of the projected object is occluded would (``m = -log(prior)`` on the
  likelihood's scale).
- ``"plain"``: ``alpha f.F' + (1 - alpha) c``. Every object pixel counts as FG; the pixels off
  the object keep the clutter score. (Not the paper's w/o-BG ablation: a background term remains.)
- ``"fg-only"`` (the paper's w/o-BG ablation as written, "only pixels in FG in the
  reconstruction loss"): ``alpha f.F'``. Every object pixel is FG and scores ``f.F'``; there is no
  background model, so pixels off the object score 0. The FG mask this mode reports is the
  object pixels whose feature matches the texture better than that zero score (``f.F' > 0``).

``loss = 1 - sum_i score_i / N`` over all N pixels of the feature map, so the modes share one
scale (``fg-only``: ``1 - sum over covered pixels of alpha f.F' / N``).

The renderers take one background vector for the whole image. The per-pixel clutter score of a
rule (``c``, or 0 for ``fg-only``) is passed exactly by one extra channel: image features
``[f_i, c_i]``, texture ``[Theta, 0]`` and background ``[0, ..., 0, 1]`` give ``f.F'`` on the
object and ``c_i`` as the background score, whatever the backend. The search from pre-rendered
maps (ntdm.inference.search_maps) applies the same :class:`PixelRule` to ``G = alpha F'`` and
``A = alpha`` (``search_maps.rule_scores``), with the same per-pixel clutter.

Terms. :class:`Objective` adds the terms of :meth:`Objective.terms` (today the size prior of
``InferenceConfig.size_prior``) to the reconstruction loss: ``total`` is what the search ranks and
Adam minimises, ``reconstruction`` what a fit reports and classification compares. A new term is
one entry in :meth:`Objective.terms`; the direct search, the search from maps
(``search_maps.objective_from_maps``), the Adam stage and the final re-score all call the
Objective, so they all see it.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

from ntdm.camera import Camera
from ntdm.renderer import Renderer, TensorCache


def clutter_scores(feature_map: Tensor, bank: Tensor, mode: str = "max") -> Tensor:
    """Per-pixel background score ``c`` [H, W] of unit features [C, H, W] against a bank [K, C]."""
    if bank.dim() == 1:
        bank = bank[None]
    if bank.dim() != 2 or bank.shape[1] != feature_map.shape[0]:
        raise ValueError(f"background bank: expected shape [K, {feature_map.shape[0]}], got {tuple(bank.shape)}")
    if mode == "mean":
        beta = F.normalize(bank.mean(0), dim=0)
        return torch.einsum("c,chw->hw", beta, feature_map)
    if mode == "max":
        return torch.einsum("kc,chw->khw", bank, feature_map).amax(0)
    raise ValueError(f"clutter: expected 'max' or 'mean', got {mode!r}")


@dataclass(frozen=True)
class PixelRule:
    """How a pixel scores under one loss mode (see the module docstring).

    ``compete``: an object pixel scores ``max(f.F', c - margin)`` (the FG/BG decision) instead of
    ``f.F'``; ``background``: the uncovered part of a pixel scores the clutter ``c`` instead of 0.
    """

    compete: bool
    background: bool
    margin: float = 0.0  # the cost of a covered pixel the background wins (compete rules only)

    @property
    def renderer_mode(self) -> str:
        """The ``Renderer.similarity`` mode that composes this rule from the augmented target."""
        return "max" if self.compete else "plain"

    def clutter(self, clutter: Tensor) -> Tensor:
        """The per-pixel background score [H, W] this rule uses: ``c``, or 0 without a background."""
        return clutter if self.background else torch.zeros_like(clutter)


PIXEL_RULES = {
    "max": PixelRule(compete=True, background=True),  # paper Eq. 6
    "plain": PixelRule(compete=False, background=True),  # every object pixel FG, clutter off the object
    "fg-only": PixelRule(compete=False, background=False),  # paper's w/o BG: only FG pixels score
}
LOSS_MODES = tuple(PIXEL_RULES)


def pixel_rule(loss_mode: str, margin: float = 0.0) -> PixelRule:
    """The :class:`PixelRule` of a loss mode with the covered-background cost ``margin`` (only the
    competing rule has one); a ValueError naming the modes otherwise."""
    if loss_mode not in PIXEL_RULES:
        raise ValueError(f"loss_mode: expected one of {LOSS_MODES}, got {loss_mode!r}")
    rule = PIXEL_RULES[loss_mode]
    if margin and not rule.compete:
        raise ValueError(f"covered_bg_cost: only the 'max' loss mode has an FG/BG decision to charge, "
                         f"got {margin} with loss_mode {loss_mode!r}")
    return replace(rule, margin=float(margin)) if margin else rule


class Target:
    """An image's features prepared for the renderer: ``[f, c]`` and the background ``[0, 1]``."""

    def __init__(self, feature_map: Tensor, bank: Tensor, clutter: str = "max"):
        if feature_map.dim() != 3:
            raise ValueError(f"feature_map: expected [C, H, W], got {tuple(feature_map.shape)}")
        self.feature_map = feature_map
        self.clutter = clutter_scores(feature_map, bank.to(feature_map), clutter)  # [H, W]
        self.augmented = torch.cat([feature_map, self.clutter[None]], 0)  # [C + 1, H, W]
        self.background = torch.zeros(feature_map.shape[0] + 1, dtype=feature_map.dtype, device=feature_map.device)
        self.background[-1] = 1.0
        self._by_rule: dict[PixelRule, Tensor] = {}

    def augmented_for(self, rule: PixelRule) -> Tensor:
        """``[f, c_rule]`` [C + 1, H, W] with the rule's per-pixel clutter (:meth:`PixelRule.clutter`);
        one tensor per rule, so a backend that converts the feature map once per tensor (Mitsuba)
        converts it once per image."""
        if rule.background:
            return self.augmented
        if rule not in self._by_rule:
            self._by_rule[rule] = torch.cat([self.feature_map, rule.clutter(self.clutter)[None]], 0)
        return self._by_rule[rule]

    @property
    def height(self) -> int:
        return self.feature_map.shape[1]

    @property
    def width(self) -> int:
        return self.feature_map.shape[2]


_AUGMENTED = TensorCache(16)


def augment_texture(texture: Tensor) -> Tensor:
    """``[Theta, 0]``: a texture [b, q, q, C] with a zero channel appended -> [b, q, q, C + 1].

    The same tensor is returned for the same unchanged texture (up to 16 textures): the search,
    the fits and the shared-pose scores of every image render one augmented texture per category,
    which the Mitsuba backend then converts to texels once (both cost more than a render at the
    paper's size: ``docs/decisions/029-texel-cache.md``). So the result is shared: do not modify
    it in place. A texture that requires grad gets a new tensor every call (its graph is the
    caller's)."""
    def make() -> Tensor:
        return torch.cat([texture, texture.new_zeros(*texture.shape[:-1], 1)], -1)

    return make() if texture.requires_grad else _AUGMENTED.get(texture, make)


class LossParts(NamedTuple):
    """What the objective says about a batch of hypotheses; ``[...]`` is the batch shape ([] or [B])."""

    total: Tensor  # [...] reconstruction + every term: what the search ranks and Adam minimises
    reconstruction: Tensor  # [...] 1 - mean(score): what a fit reports and classification compares
    terms: dict[str, Tensor]  # name -> [...] each added term, weight included (only the active ones)
    score: Tensor | None  # [..., H, W] per-pixel score (None from pre-rendered maps)
    foreground: Tensor | None  # [..., H, W] bool FG (visible object) decision
    coverage: Tensor | None  # [..., H, W] float amodal coverage alpha


class Objective:
    """The inference objective of one image: reconstruction loss under ``loss_mode`` plus terms.

    ``size_prior`` (weight w) adds ``w (log(d / distance)^2 + mean(log s'^2))`` per hypothesis,
    d the camera distance and s' [3] the instance scale (see ``InferenceConfig.size_prior``); it is
    0 at the search's hypotheses (distance ``distance``, scale 1).
    """

    def __init__(self, target: Target, loss_mode: str = "max", size_prior: float = 0.0, distance: float = 5.0,
                 covered_bg_cost: float = 0.0):
        if not size_prior >= 0:
            raise ValueError(f"size_prior: expected >= 0, got {size_prior}")
        self.target = target
        self.loss_mode = loss_mode
        self.rule = pixel_rule(loss_mode, covered_bg_cost)
        self.size_prior = float(size_prior)
        self.distance = float(distance)

    @staticmethod
    def from_config(target: Target, cfg) -> "Objective":
        """The objective an ``InferenceConfig`` asks for."""
        return Objective(target, cfg.loss_mode, cfg.size_prior, cfg.distance, cfg.covered_bg_cost)

    def terms(self, camera: Camera, scale: Tensor | None = None, z: Tensor | None = None) -> dict[str, Tensor]:
        """The terms added to the reconstruction loss, [...] each, for hypotheses with cameras
        ``camera`` (batch [...]), instance scales [..., 3] (None: 1) and latents [..., K] (None:
        not used by any term today). Only active terms (non-zero weight) appear."""
        out = {}
        if self.size_prior > 0:
            d = camera.distance
            prior = (d / self.distance).log().square()
            if scale is not None:
                prior = prior + scale.log().square().mean(-1)
            out["size_prior"] = self.size_prior * prior
        return out

    def parts(self, reconstruction: Tensor, terms: dict[str, Tensor], score=None, foreground=None,
               coverage=None) -> LossParts:
        """The :class:`LossParts` of a reconstruction loss and its ``terms`` (``total`` their sum)."""
        total = reconstruction
        for value in terms.values():
            total = total + value.reshape(total.shape)
        return LossParts(total, reconstruction, terms, score, foreground, coverage)

    def __call__(self, renderer: Renderer, verts: Tensor, faces: Tensor, template: Tensor, texture_aug: Tensor,
                 camera: Camera, scale: Tensor | None = None, z: Tensor | None = None,
                 foreground: bool = True) -> LossParts:
        """Render and score meshes ``verts`` [V, 3] or [B, V, 3] (``faces``, ``template`` as the
        renderer takes them) with the augmented texture
        ``[Theta, 0]`` (:func:`augment_texture`) under ``camera``; ``scale`` / ``z`` the
        hypotheses' instance scales and latents for the terms. Differentiable in verts and camera.
        ``foreground=False``: the caller needs no FG decision (a search, an Adam step), which a
        backend may then skip (``LossParts.foreground`` None)."""
        out = renderer.similarity(verts, faces, template, texture_aug, camera, self.target.augmented_for(self.rule),
                                  self.target.background, mode=self.rule.renderer_mode, foreground=foreground,
                                  margin=self.rule.margin)
        return self.parts(out.loss, self.terms(camera, scale, z), out.score, out.foreground, out.mask)

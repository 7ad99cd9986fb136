"""The coverage cost of a category: what covering clutter is worth under Eq. 6, charged when
categories are compared.

Under the ``"max"`` rule every pixel the object covers scores ``c + max(f.F' - c, 0)``: at least
the clutter score, and more wherever the rendered feature happens to match better than the
clutter, even on background or an occluder. A category whose silhouette covers more pixels
therefore collects more of these chance gains, and under occlusion a bulky model laid over
another category's object and its occluders can win the comparison (in the demo, heavily
occluded aeroplanes called cars: ``docs/decisions/004-size-prior.md``; the cost's effect:
``docs/decisions/005-coverage-cost.md``).

:func:`coverage_cost` prices that chance per image: ``gamma``, the mean gain
``max(f_p . F'_q - c_p, 0)`` over pairs of an uncovered pixel p (image feature f_p, clutter score
c_p: what clutter looks like in this image) and a covered pixel q (the category's rendered
feature F'_q at its best search hypothesis), times the hypothesis's coverage ``sum(alpha) / N``
(the loss's normalisation). Adding it to a category's loss compares categories by what their
covered pixels gain beyond chance. No weight to tune: gamma comes from the image and the
category's own texture. It changes which category wins (``InferenceConfig.coverage_cost``),
never what a fit minimises: charging coverage in the fit would also charge the occluded parts of
the true object, which score ``c`` and gain nothing, and shrink its amodal mask.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ntdm.camera import Camera
from ntdm.renderer import Renderer

UNCOVERED = 1e-3  # a pixel with coverage below this is clutter for the estimate
COVERED = 0.5  # ... and one above this a rendered object pixel


def chance_gain(feature_map: Tensor, clutter: Tensor, rendered: Tensor, coverage: Tensor,
                margin: float = 0.0) -> Tensor:
    """``gamma`` (a scalar): mean of ``max(f_p . F'_q - c_p, -margin)`` over uncovered pixels p and
    covered pixels q: what covering a clutter pixel is worth under the rule with covered-background
    cost ``margin`` (ntdm.inference.objective). feature_map f [C, H, W] (unit), clutter c [H, W],
    rendered F' [C, H, W], coverage alpha [H, W]. 0 when either set is empty."""
    off = coverage < UNCOVERED
    on = coverage > COVERED
    if not bool(off.any()) or not bool(on.any()):
        return feature_map.new_zeros(())
    f = feature_map[:, off].T  # [n_off, C]
    F_on = rendered[:, on]  # [C, n_on]
    return (f @ F_on - clutter[off][:, None]).clamp_min(-margin).mean()


def coverage_cost(renderer: Renderer, model, texture: Tensor, feature_map: Tensor, clutter: Tensor,
                  camera: Camera, z: Tensor, margin: float = 0.0) -> tuple[float, float, float]:
    """(cost, gamma, coverage) of one category at one hypothesis: the mesh of latent ``z`` [K]
    (scale 1) under ``camera`` (feature-map size), its texture [b, q, q, C] rendered against the
    image's unit features [C, H, W] and clutter scores [H, W]; cost = gamma * coverage, coverage
    = sum(alpha) / (H W)."""
    dev = feature_map.device
    with torch.no_grad(), renderer.loop_threads(), renderer.common_samples():
        verts = model(z[None].to(dev), torch.ones(1, 3, device=dev))[0]
        out = renderer.render(verts, model.faces, model.template, texture, camera)
    gamma = chance_gain(feature_map, clutter, out.features.float(), out.mask.float(), margin)
    cover = float(out.mask.float().mean())
    return float(gamma) * cover, float(gamma), cover


def best_hypothesis_cost(renderer: Renderer, model, texture: Tensor, feature_map: Tensor, clutter: Tensor,
                         camera0: Camera, search: tuple[Tensor, Tensor, Tensor], distance: float,
                         margin: float = 0.0) -> tuple[float, float, float]:
    """:func:`coverage_cost` at the best hypothesis of an initial search (losses [P, k], poses
    [P, 3], latents [k, K]) at ``distance``, with ``camera0``'s principal point, focal and size."""
    losses, poses, latents = search
    i = int(torch.argmin(losses))
    p, j = divmod(i, losses.shape[1])
    dev = feature_map.device
    a, e, t = (poses[p, n].to(dev) for n in range(3))
    cam = Camera(a, e, t, torch.tensor(float(distance), device=dev), camera0.principal, camera0.height,
                 camera0.width, camera0.focal)
    return coverage_cost(renderer, model, texture, feature_map, clutter, cam, latents[j], margin)

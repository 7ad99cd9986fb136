"""The Adam fits of render-and-compare inference, and the fits of every candidate category.

:func:`optimize_many` runs Adam on azimuth, elevation, theta, distance, (principal offset),
shape latent z and log instance scale for many starts at once, with a convergence stop
(:func:`converged`); :func:`fit_categories` fits the best starts of every candidate category's
search together (ntdm.inference.search picks them) and keeps one fit per category
(ntdm.inference.choice chooses among its starts). Every loss here is the one
:class:`~ntdm.inference.objective.Objective` of the image.
"""
from __future__ import annotations

import time
from contextlib import nullcontext
from dataclasses import dataclass, field

import torch
from torch import Tensor

from ntdm.camera import Camera
from ntdm.inference.choice import StartOutcome, chosen_start
from ntdm.inference.config import InferenceConfig
from ntdm.inference.objective import LossParts, Objective, Target, augment_texture
from ntdm.inference.search import Search, flip_points, starting_points
from ntdm.io import to_list
from ntdm.renderer import Renderer


@dataclass
class Hypothesis:
    """A pose + shape; tensors of shape [] except principal [2], z [K], scale [3]."""

    azimuth: Tensor
    elevation: Tensor
    theta: Tensor
    distance: Tensor
    principal: Tensor  # (px, py) in feature-map pixels
    z: Tensor
    scale: Tensor  # instance scale s'

    def camera(self, height: int, width: int, focal: float) -> Camera:
        return Camera(self.azimuth, self.elevation, self.theta, self.distance, self.principal,
                      height, width, focal)


@dataclass
class CategoryFit:
    """The converged fit of one category; masks at feature-map resolution."""

    category: str
    start: Hypothesis  # best hypothesis of the initial search
    result: Hypothesis  # after optimisation
    init_loss: float  # loss of the best initial hypothesis
    loss: float  # final reconstruction loss
    losses: list[float] = field(default_factory=list)  # per optimisation step
    loss_parts: dict[str, float] = field(default_factory=dict)  # final total, reconstruction and terms
    verts: Tensor | None = None  # [V, 3] fitted mesh, object frame
    foreground: Tensor | None = None  # [h, w] bool FG (visible object) at the fit
    coverage: Tensor | None = None  # [h, w] float amodal coverage at the fit
    steps: int = 0  # Adam steps run (the convergence stop may end a fit before cfg.steps)
    skipped_steps: int = 0  # of those, steps whose gradient was NaN/inf and was not applied
    init_time_s: float = 0.0
    time_s: float = 0.0
    # Every start fitted for this category, in the order fitted (the search's best first, flip
    # starts last); the chosen one gave this fit
    starts: list[StartOutcome] = field(default_factory=list)


def converged(losses: list[float], window: int, tol: float) -> bool:
    """The convergence stop: True when the mean loss of the last ``window`` steps is not at
    least ``tol`` below the mean of the ``window`` steps before (so at least ``2 window`` steps
    ran); ``window = 0`` never stops. Means over a window, because a Mitsuba loss carries
    sampling noise of a few 1e-3 from step to step."""
    if window < 1 or len(losses) < 2 * window:
        return False
    before = sum(losses[-2 * window:-window]) / window
    last = sum(losses[-window:]) / window
    return before - last < tol


@dataclass
class FitProblem:
    """One Adam fit to run: a category's model and (augmented) texture against one image."""

    renderer: Renderer
    model: object
    texture_aug: Tensor  # [b, q, q, C + 1]
    target: Target
    focal: float
    start: Hypothesis


@dataclass
class FitTrace:
    """What :func:`optimize_many` returns per problem."""

    result: Hypothesis
    losses: list[float]  # the objective (loss + size prior) of each step run
    skipped_steps: int  # steps whose gradient was NaN/inf and so not applied


def project_to_simplex(z: Tensor) -> Tensor:
    """The Euclidean projection of each row of ``z`` [..., K] onto the probability simplex
    {w : w >= 0, sum(w) = 1}: ``max(z - tau, 0)`` with the row's threshold ``tau`` found by sorting
    (Held, Wolfe and Crowder 1974; Duchi et al. 2008). Same shape, dtype and device."""
    u = torch.sort(z, dim=-1, descending=True).values
    css = u.cumsum(-1) - 1.0
    k = torch.arange(1, z.shape[-1] + 1, device=z.device, dtype=z.dtype)
    rho = (u - css / k > 0).sum(-1, keepdim=True)  # the number of positive entries, >= 1
    tau = css.gather(-1, rho - 1) / rho.to(z.dtype)
    return (z - tau).clamp_min(0.0)


class _Adam:
    """The optimiser state of one fit: its own leaf tensors, Adam and learning-rate schedule."""

    def __init__(self, problem: FitProblem, cfg: InferenceConfig):
        st = problem.start
        self.problem = problem
        self.angles = [t.clone().requires_grad_(True) for t in (st.azimuth, st.elevation, st.theta, st.distance)]
        self.offset = torch.zeros(2, device=st.principal.device, requires_grad=cfg.optimize_principal)
        self.z = st.z.clone().requires_grad_(not cfg.fix_shape)
        self.log_scale = st.scale.log().clone().requires_grad_(cfg.optimize_scale)
        self.params = self.angles + [t for t in (self.offset, self.z, self.log_scale) if t.requires_grad]
        self.optim = torch.optim.Adam(self.params, lr=cfg.lr, betas=cfg.betas)
        self.sched = torch.optim.lr_scheduler.StepLR(self.optim, step_size=max(1, cfg.steps // 3),
                                                     gamma=cfg.lr_decay)
        self.simplex = cfg.latent_simplex and not cfg.fix_shape
        self.losses: list[float] = []
        self.skipped = 0
        self.done = cfg.steps == 0

    def step(self, loss: float) -> None:
        if any(not bool(torch.isfinite(t.grad).all()) for t in self.params if t.grad is not None):
            # A rare degenerate sample (e.g. a sliver at the silhouette) gave a NaN/inf gradient:
            # skip this step rather than let one bad estimate destroy the fit.
            self.optim.zero_grad(set_to_none=True)
            self.skipped += 1
        self.optim.step()
        self.sched.step()
        self.optim.zero_grad(set_to_none=True)
        with torch.no_grad():  # keep the camera in front of the object
            self.angles[3].clamp_(min=0.5)
            if self.simplex:
                self.z.copy_(project_to_simplex(self.z))
        self.losses.append(loss)

    def hypothesis(self) -> Hypothesis:
        a, e, t, d = (x.detach() for x in self.angles)
        st = self.problem.start
        return Hypothesis(a, e, t, d, (st.principal + self.offset).detach(), self.z.detach(),
                          self.log_scale.exp().detach())


def _group_key(p: FitProblem) -> tuple:
    # Problems that can share one batched render: same renderer, mesh model, texture and image.
    return id(p.renderer), id(p.model), id(p.texture_aug), id(p.target), float(p.focal)


def _batched_loss(fits: list[_Adam], objective: Objective) -> LossParts:
    """The objective's parts ([n] each) of fits sharing renderer, model, texture and target, in
    one batched render; Adam minimises ``total``."""
    p = fits[0].problem
    z = torch.stack([f.z for f in fits])
    scale = torch.stack([f.log_scale for f in fits]).exp()
    verts = p.model(z, scale)  # [n, V, 3]
    a, e, t, d = (torch.stack([f.angles[i] for f in fits]) for i in range(4))
    principal = torch.stack([f.problem.start.principal + f.offset for f in fits])
    cam = Camera(a, e, t, d, principal, p.target.height, p.target.width, p.focal)
    return objective(p.renderer, verts, p.model.faces, p.model.template, p.texture_aug, cam, scale, z,
                     foreground=False)


def optimize_many(problems: list[FitProblem], cfg: InferenceConfig) -> list[FitTrace]:
    """Adam on every problem at once: each step renders the active fits of a group (same
    renderer, model, texture and image, e.g. the ``--starts`` of one category) as one batch.

    Each fit keeps its own Adam state and schedule and gets the loss and gradient it would get
    alone (up to float rounding), so the result is that of running the problems one after the
    other (with the raster backend within 2e-3 rad after 12 steps, Adam carrying the rounding
    of another summation order; the Mitsuba backend's samples differ). A fit stops after ``cfg.steps`` steps or at the convergence stop
    (:func:`converged` with ``cfg.converge_window``, ``cfg.converge_tol``).
    """
    fits = [_Adam(p, cfg) for p in problems]
    groups: dict[tuple, list[_Adam]] = {}
    for f in fits:
        groups.setdefault(_group_key(f.problem), []).append(f)
    objectives = {key: Objective.from_config(members[0].problem.target, cfg) for key, members in groups.items()}
    with problems[0].renderer.loop_threads() if problems else nullcontext():
        _adam_loop(fits, groups, objectives, cfg)
    return [FitTrace(f.hypothesis(), f.losses, f.skipped) for f in fits]


def _adam_loop(fits: list[_Adam], groups: dict[tuple, list[_Adam]], objectives: dict, cfg: InferenceConfig) -> None:
    while any(not f.done for f in fits):
        for key, members in groups.items():
            active = [f for f in members if not f.done]
            if not active:
                continue
            loss = _batched_loss(active, objectives[key]).total.reshape(len(active))
            loss.sum().backward()  # each fit's leaves get their own loss's gradient
            for f, value in zip(active, to_list(loss)):
                f.step(value)
                f.done = len(f.losses) >= cfg.steps or converged(f.losses, cfg.converge_window, cfg.converge_tol)


def fit_categories(renderer: Renderer, models: dict, textures: dict[str, Tensor], target: Target, camera0: Camera,
                   cfg: InferenceConfig, searches: dict[str, Search],
                   init_times: dict[str, float] | None = None) -> dict[str, CategoryFit]:
    """Adam from the ``cfg.starts`` best well-separated hypotheses of each category's search (and,
    with ``cfg.flip_start``, their azimuth flips: :func:`flip_points`), all
    categories and starts in one :func:`optimize_many`; per category the start with the lowest
    final loss wins, a flip start's loss counted ``cfg.flip_margin`` higher (:func:`chosen_start`).
    ``textures`` are the plain [b, q, q, C] textures; ``searches`` the initial search results per
    category (ntdm.inference.search). Every start's outcome is in ``CategoryFit.starts``."""
    t0 = time.perf_counter()
    problems, owner = [], []
    augmented = {c: augment_texture(textures[c]) for c in searches}
    dev = camera0.principal.device
    for c, (losses, poses, latents) in searches.items():
        grid = poses.cpu()
        points = starting_points(losses, grid, cfg.starts)
        flips = flip_points(losses, grid, points) if cfg.flip_start else []
        for k, (pi, li) in enumerate(points + flips):
            a, e, t = poses[pi].to(dev)
            start = Hypothesis(a.clone(), e.clone(), t.clone(), torch.tensor(cfg.distance, device=dev),
                               camera0.principal.clone(), latents[li].to(dev).clone(), torch.ones(3, device=dev))
            problems.append(FitProblem(renderer, models[c], augmented[c], target, camera0.focal, start))
            owner.append((c, pi, li, k >= len(points)))
    traces = optimize_many(problems, cfg)
    objective = Objective.from_config(target, cfg)
    outcomes: dict[str, list[StartOutcome]] = {}  # every start's outcome per category, in the order fitted
    finals: dict[str, list[tuple]] = {}  # and what its CategoryFit would hold
    with torch.no_grad():
        for (c, pi, li, flip), prob, tr in zip(owner, problems, traces):
            model, h, st = models[c], tr.result, prob.start
            verts = model(h.z, h.scale)
            out = objective(renderer, verts, model.faces, model.template, augmented[c],
                            h.camera(target.height, target.width, camera0.focal), h.scale, h.z)
            outcomes.setdefault(c, []).append(StartOutcome(
                start=(float(st.azimuth), float(st.elevation), float(st.theta)),
                result=(float(h.azimuth), float(h.elevation), float(h.theta), float(h.distance)),
                loss=float(out.reconstruction), flip=flip))
            finals.setdefault(c, []).append((pi, li, st, tr, verts, out))
    fits: dict[str, CategoryFit] = {}
    for c, starts in outcomes.items():
        k = chosen_start(starts, cfg.flip_margin)
        starts[k].chosen = True
        pi, li, st, tr, verts, out = finals[c][k]
        parts = {"total": float(out.total), "reconstruction": starts[k].loss,
                 **{name: float(t) for name, t in out.terms.items()}}
        fits[c] = CategoryFit(
            category=c, start=st, result=tr.result, init_loss=float(searches[c][0][pi, li]),
            loss=starts[k].loss, losses=tr.losses, loss_parts=parts, verts=verts.detach(),
            foreground=out.foreground.detach(), coverage=out.coverage.detach(), steps=len(tr.losses),
            skipped_steps=tr.skipped_steps, starts=starts,
        )
    fit_time = (time.perf_counter() - t0) / max(1, len(fits))  # the joint loop's time, shared out
    for c, f in fits.items():
        f.init_time_s = (init_times or {}).get(c, 0.0)
        f.time_s = f.init_time_s + fit_time
    return fits



"""Settings of render-and-compare inference, with the paper's values as defaults.

``InferenceConfig()`` is the paper/NeMo recipe (144 initial poses, Adam lr 0.05, 300 steps,
NeMo's betas (0.4, 0.6) and x0.2 learning-rate decay at every third of the steps);
:func:`cpu_config` is the smaller CPU default of ``ntdm infer`` and the demo (fewer steps, the
same grid, the size prior on).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

from ntdm.inference.objective import LOSS_MODES  # "max", "plain", "fg-only": the per-pixel rules there

LATENT_INITS = ("onehot", "average", "random")
CLUTTER_MODES = ("max", "mean")
SEARCH_MODES = ("cached", "direct")
CLASSIFY_MODES = ("separate", "shared-pose")


@dataclass(frozen=True)
class InferenceConfig:
    # ---- initial search (paper Sec. 4 "Inference", following NeMo) ----
    n_azimuth: int = 12  # azimuths evenly over [0, 2 pi)
    n_elevation: int = 4  # elevations evenly over [elevation_range]
    elevation_range: tuple[float, float] = (-math.pi / 6, math.pi / 3)
    n_theta: int = 3  # in-plane rotations evenly over [theta_range]
    theta_range: tuple[float, float] = (-math.pi / 6, math.pi / 6)
    distance: float = 5.0  # NeMo's crops normalise objects to distance 5
    latent_init: str = "onehot"  # one z per CAD subtype; "average" (k=1) or "random" (k subtypes)
    # latent_init="random": each image's k latents are one of this many seeded draws (its own
    # generator picks which), so the search maps of every draw are rendered once; 0 = a fresh
    # draw per image, which must search directly (every hypothesis rendered for every image).
    random_pool: int = 8
    init_batch: int = 48  # hypotheses per batched render of the initial search
    # "cached": score the grid against maps rendered once per model (ntdm.inference.search_maps;
    # exact for the raster backend, the same choice within a documented bound for Mitsuba);
    # "direct": render every hypothesis for every image (the reference). latent_init="random"
    # with random_pool=0 draws new latents per image, so it always searches directly.
    # docs/decisions/023-cached-search-maps.md
    search: str = "cached"
    # The cached search's exact re-rank: the search_rerank best hypotheses by the maps are
    # rendered again as the direct search renders them (the same objective, the same samples:
    # ntdm.renderer.common_samples) and ranked by those losses, so the cached search picks what
    # the direct one picks whenever the direct search's best is among them (the maps' float16
    # values and, for Mitsuba, their max of the pixel average against the direct search's
    # per-sample max break near-ties differently). 0 = rank by the maps alone. 4 is the fewest
    # that picked the direct search's hypothesis on every image: docs/decisions/012-search-rerank.md
    search_rerank: int = 4
    # Dr.Jit CPU threads while inferring with the Mitsuba backend (None: all cores). With one,
    # the gradients' scatter-adds run in a fixed order, so the llvm variant's fits reproduce bit
    # for bit; with two, the float order of the adds varies and a 30-step fit moves by a median
    # of ~1 degree between identical runs. One by default: the default engine must reproduce
    # (docs/decisions/201-reproducible-mitsuba.md has the measured cost). No effect on the CUDA
    # variant's atomics.
    render_threads: int | None = 1
    search_margin: int = 4  # feature pixels of principal-point shift the maps serve before a re-render
    search_dtype: str = "float16"  # storage of the maps ("float32" doubles their memory)
    # hypotheses scored at once, which bounds the working memory
    # (docs/decisions/030-search-maps-product-sum.md)
    search_chunk: int = 64
    # ---- optimisation ----
    starts: int = 1  # optimise from this many best, mutually >= 45 degrees apart, initial poses; keep the best
    # Beside each start, also its azimuth flip: the grid pose nearest (a + pi, e, theta) with that
    # pose's best latent (ntdm.inference.fit.flip_points), fitted in the same batch. The coarse
    # search sometimes picks the front/back mirror of a car whose refined true pose scores
    # lower; the fit from the mirror cannot get there, a start 180 degrees away can. Doubles the
    # fits. Off in the paper's recipe; on, with flip_margin 0.003, in cpu_config
    # (docs/decisions/003-flip-start-margin.md).
    flip_start: bool = False
    # How much lower (in reconstruction loss, 1 - mean score) a flip start's final loss must be
    # than the chosen start's for the flip to win; 0: the lower loss wins. The model prefers the
    # mirror of some aeroplanes by a few thousandths, so with no margin the flip
    # start loses about as many right poses as it wins back; the search's own pick carries the
    # coarse evidence, which the margin keeps unless the flip is clearly better.
    flip_margin: float = 0.0
    steps: int = 300
    lr: float = 0.05
    betas: tuple[float, float] = (0.4, 0.6)  # NeMo's inference Adam
    lr_decay: float = 0.2  # multiply the learning rate by this at every third of the steps
    # Convergence stop (ntdm.inference.fit.converged): a fit ends early when the mean loss of its
    # last `converge_window` steps is less than `converge_tol` below that of the window before;
    # converge_window = 0 always runs `steps` (docs/decisions/025-adam-steps-and-convergence-stop.md).
    converge_window: int = 10
    converge_tol: float = 1e-3
    optimize_principal: bool = False  # principal-point offset (feature-map pixels)
    fix_shape: bool = False  # the paper's "fix shape" ablation: z = average latent, not optimised
    # Keep z on the probability simplex (non-negative weights of the training CADs' one-hot
    # latents, summing to 1) after every Adam step: the shape stays inside the span the shape
    # model was fitted on instead of extrapolating past it. False: z is free (the paper).
    latent_simplex: bool = False
    optimize_scale: bool = True  # instance scale s' (per axis, optimised in log space)
    # Size prior: Adam minimises loss + size_prior * (log(d / distance)^2 + mean(log s'^2)).
    # Eq. 6 never charges a larger silhouette (an object pixel scores max(f.F', c) >= c), so
    # distance and instance scale drift to cover occluders and background; NeMo's crops put
    # every object at distance 5 and the shape model carries the category's size. The
    # reported loss (classification) stays the reconstruction loss. 0 = the paper; cpu_config's
    # 0.2: docs/decisions/004-size-prior.md
    size_prior: float = 0.0
    # ---- loss ----
    # "max": FG/BG per pixel (paper Eq. 6); "fg-only": the paper's w/o-BG ablation (object pixels
    # score f.F', nothing else scores); "plain": object pixels all FG, the clutter term kept off
    # the object (ntdm.inference.objective)
    loss_mode: str = "max"
    # beta: the normalised bank mean (NeMo's inference), or per pixel the best-matching bank entry.
    # "mean" is the default: with "max" the best of ~500 background features beats the texture on
    # most object pixels even at the true pose, which flattens the loss over poses
    # (docs/decisions/006-clutter-bank-mean.md).
    clutter: str = "mean"
    # What a pixel of the projected object costs when the background explains it better than the
    # texture (the "max" rule's BG pixels inside the object score c - covered_bg_cost instead of c;
    # ntdm.inference.objective): 0 is the paper's Eq. 6, under which covering clutter is free.
    covered_bg_cost: float = 0.0
    # ---- classification ----
    prune_top: int | None = None  # fit only the categories with the best initial losses
    # "separate": the class whose own fit (pose and shape) ends with the lowest reconstruction
    # loss; "shared-pose": the paper's rule, every class's mesh (average latent, scale 1) scored
    # under the best fit's camera, lowest loss wins. Both are computed and reported; this picks
    # the result's `category` (ntdm.inference.pipeline.infer_image).
    classify: str = "separate"
    # Charge each category, when categories are compared (the pruning after the search and the
    # choice among the fitted ones), the chance gain of the pixels it covers
    # (ntdm.inference.coverage): Eq. 6 pays a covered clutter pixel max(f.F' - c, 0) >= 0, so a
    # bulkier model wins under occlusion. The fits themselves are unchanged. "max" loss mode only.
    # On in cpu_config: docs/decisions/005-coverage-cost.md
    coverage_cost: bool = False
    # ---- features ----
    # Stride of the compared feature map: None = the backbone's (8), or 4 / 2 by upsampling its
    # features bilinearly (4x / 16x the pixels to render, for little gain in pose: not the
    # default; docs/decisions/021-demo-feature-channels.md).
    feature_stride: int | None = None
    # ---- renderer ----
    renderer_settings: dict = field(default_factory=dict)

    @property
    def latents_per_image(self) -> bool:
        """Whether each image draws its own start latents (random, no pool, shapes not fixed):
        search maps rendered once cannot serve them, so the search renders directly."""
        return self.latent_init == "random" and not self.fix_shape and self.random_pool == 0

    def __post_init__(self) -> None:
        if self.latent_init not in LATENT_INITS:
            raise ValueError(f"latent_init: expected one of {LATENT_INITS}, got {self.latent_init!r}")
        if self.loss_mode not in LOSS_MODES:
            raise ValueError(f"loss_mode: expected one of {LOSS_MODES}, got {self.loss_mode!r}")
        if self.clutter not in CLUTTER_MODES:
            raise ValueError(f"clutter: expected one of {CLUTTER_MODES}, got {self.clutter!r}")
        if self.classify not in CLASSIFY_MODES:
            raise ValueError(f"classify: expected one of {CLASSIFY_MODES}, got {self.classify!r}")
        if self.search not in SEARCH_MODES:
            raise ValueError(f"search: expected one of {SEARCH_MODES}, got {self.search!r}")
        if self.search_dtype not in ("float16", "float32"):
            raise ValueError(f"search_dtype: expected 'float16' or 'float32', got {self.search_dtype!r}")
        if not self.size_prior >= 0:
            raise ValueError(f"size_prior: expected >= 0, got {self.size_prior}")
        if self.random_pool < 0:
            raise ValueError(f"random_pool: expected >= 0 draws (0: a fresh draw per image), got {self.random_pool}")
        if self.search_margin < 0 or self.converge_window < 0 or self.search_rerank < 0:
            raise ValueError(f"search_margin, converge_window and search_rerank: expected >= 0, got "
                             f"{self.search_margin}, {self.converge_window}, {self.search_rerank}")
        for name in ("n_azimuth", "n_elevation", "n_theta", "init_batch", "starts", "search_chunk"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected >= 1, got {getattr(self, name)}")
        if self.steps < 0:
            raise ValueError(f"steps: expected >= 0, got {self.steps}")
        if self.render_threads is not None and self.render_threads < 1:
            raise ValueError(f"render_threads: expected None or >= 1, got {self.render_threads}")
        if not (math.isfinite(self.flip_margin) and self.flip_margin >= 0):
            raise ValueError(f"flip_margin: expected a finite number >= 0, got {self.flip_margin}")
        if not (math.isfinite(self.covered_bg_cost) and self.covered_bg_cost >= 0):
            raise ValueError(f"covered_bg_cost: expected a finite number >= 0, got {self.covered_bg_cost}")
        if self.covered_bg_cost and self.loss_mode != "max":
            raise ValueError(f"covered_bg_cost: only the 'max' loss mode charges covered background, "
                             f"got loss_mode {self.loss_mode!r}")
        if self.prune_top is not None and self.prune_top < 1:
            raise ValueError(f"prune_top: expected None or >= 1, got {self.prune_top}")

    @property
    def n_poses(self) -> int:
        return self.n_azimuth * self.n_elevation * self.n_theta

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "InferenceConfig":
        d = dict(d)
        for key in ("elevation_range", "theta_range", "betas"):
            if key in d:
                d[key] = tuple(d[key])
        return InferenceConfig(**d)


def cpu_config(**overrides) -> InferenceConfig:
    """The CPU default: the paper's 144-pose grid and recipe with these changes, each chosen by a
    measurement on the demo's model (the numbers are in the decision records):

    - 60 Adam steps instead of 300, with the convergence stop
      (``docs/decisions/025-adam-steps-and-convergence-stop.md``);
    - the size prior at 0.2: tighter amodal masks, the pose unchanged
      (``docs/decisions/004-size-prior.md``);
    - the coverage cost in the comparison of categories: fewer occluded objects given the bulkier
      category (``docs/decisions/005-coverage-cost.md``);
    - the flip start with a margin of 0.003: fewer front/back flips, at twice the fits
      (``docs/decisions/003-flip-start-margin.md``);
    - a covered-background cost of 0.3: an object pixel that the background explains better than
      the texture costs, so fits no longer swell over clutter and occluders
      (``docs/decisions/032-covered-background-cost.md``);
    - the paper's shared-pose classification rule instead of comparing separate fits
      (``docs/decisions/033-shared-pose-classification.md``).

    ``overrides`` replace any field of the result.
    """
    return replace(InferenceConfig(steps=60, init_batch=36, size_prior=0.2, coverage_cost=True, flip_start=True,
                                   flip_margin=0.003, covered_bg_cost=0.3, classify="shared-pose"), **overrides)

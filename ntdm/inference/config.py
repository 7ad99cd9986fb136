"""Settings of render-and-compare inference, with the paper's values as defaults.

``InferenceConfig()`` is the paper/NeMo recipe (144 initial poses, Adam lr 0.05, 300 steps,
NeMo's betas (0.4, 0.6) and x0.2 learning-rate decay at every third of the steps);
:func:`cpu_config` is the faster CPU default of ``ntdm infer`` and the demo (fewer steps, a finer
grid read from pre-rendered maps, only the best category fitted, the size prior on).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

from ntdm.inference.objective import LOSS_MODES  # "max", "plain", "fg-only": the per-pixel rules there
from ntdm.settings import (
    BOOL,
    NON_NEGATIVE_INT,
    NON_NEGATIVE_NUMBER,
    ONE_OF,
    OPTIONAL_NON_NEGATIVE_NUMBER,
    OPTIONAL_POSITIVE_INT,
    POSITIVE_INT,
    POSITIVE_NUMBER,
    Check,
    Settings,
    setting,
)

LATENT_INITS = ("onehot", "average", "random")
CLUTTER_MODES = ("max", "mean")
SEARCH_MODES = ("cached", "direct")
CLASSIFY_MODES = ("separate", "shared-pose")
SEARCH_DTYPES = ("float16", "float32")
RANGE = Check(lambda v: len(v) == 2 and all(math.isfinite(x) for x in v) and v[0] <= v[1],
              "a (lo, hi) pair of finite numbers, lo <= hi")
BETAS = Check(lambda v: len(v) == 2 and all(0 <= x < 1 for x in v), "a pair of Adam betas in [0, 1)")


@dataclass(frozen=True)
class InferenceConfig(Settings):
    """The settings of render-and-compare inference (every field checked on construction:
    ntdm.settings)."""

    # ---- initial search (paper Sec. 4 "Inference", following NeMo) ----
    n_azimuth: int = setting(12, POSITIVE_INT)  # azimuths evenly over [0, 2 pi)
    n_elevation: int = setting(4, POSITIVE_INT)  # elevations evenly over [elevation_range]
    elevation_range: tuple[float, float] = setting((-math.pi / 6, math.pi / 3), RANGE)
    n_theta: int = setting(3, POSITIVE_INT)  # in-plane rotations evenly over [theta_range]
    theta_range: tuple[float, float] = setting((-math.pi / 6, math.pi / 6), RANGE)
    distance: float = setting(5.0, POSITIVE_NUMBER)  # NeMo's crops normalise objects to distance 5
    # one z per CAD subtype; "average" (k=1) or "random" (k subtypes)
    latent_init: str = setting("onehot", ONE_OF(LATENT_INITS))
    # latent_init="random": each image's k latents are one of this many seeded draws (its own
    # generator picks which), so the search maps of every draw are rendered once; 0 = a fresh
    # draw per image, which must search directly (every hypothesis rendered for every image).
    random_pool: int = setting(8, NON_NEGATIVE_INT)
    init_batch: int = setting(48, POSITIVE_INT)  # hypotheses per batched render of the initial search
    # "cached": score the grid against maps rendered once per model (ntdm.inference.search_maps;
    # exact for the raster backend, the same choice within a documented bound for Mitsuba);
    # "direct": render every hypothesis for every image (the reference). latent_init="random"
    # with random_pool=0 draws new latents per image, so it always searches directly.
    # docs/decisions/023-cached-search-maps.md
    search: str = setting("cached", ONE_OF(SEARCH_MODES))
    # The cached search's exact re-rank: the search_rerank best hypotheses by the maps are
    # rendered again as the direct search renders them (the same objective, the same samples:
    # Renderer.common_samples) and ranked by those losses, so the cached search picks what
    # the direct one picks whenever the direct search's best is among them (the maps' float16
    # values and, for Mitsuba, their max of the pixel average against the direct search's
    # per-sample max break near-ties differently). 0 = rank by the maps alone. 4 is the fewest
    # that picked the direct search's hypothesis on every image: docs/decisions/012-search-rerank.md
    search_rerank: int = setting(4, NON_NEGATIVE_INT)
    # Dr.Jit CPU threads while inferring with the Mitsuba backend (None: all cores). With one,
    # the gradients' scatter-adds run in a fixed order, so the llvm variant's fits reproduce bit
    # for bit; with two, the float order of the adds varies and a 30-step fit moves by a median
    # of ~1 degree between identical runs. One by default: the default engine must reproduce
    # (docs/decisions/201-reproducible-mitsuba.md has the measured cost). No effect on the CUDA
    # variant's atomics.
    render_threads: int | None = setting(1, OPTIONAL_POSITIVE_INT)
    # feature pixels of principal-point shift the maps serve before a re-render
    search_margin: int = setting(4, NON_NEGATIVE_INT)
    search_dtype: str = setting("float16", ONE_OF(SEARCH_DTYPES))  # storage of the maps ("float32": twice the memory)
    # hypotheses scored at once, which bounds the working memory
    # (docs/decisions/030-search-maps-product-sum.md)
    search_chunk: int = setting(64, POSITIVE_INT)
    # ---- optimisation ----
    # optimise from this many best, mutually >= 45 degrees apart, initial poses; keep the best
    starts: int = setting(1, POSITIVE_INT)
    # Beside each start, also its azimuth flip: the grid pose nearest (a + pi, e, theta) with that
    # pose's best latent (ntdm.inference.search.flip_points), fitted in the same batch. The coarse
    # search sometimes picks the front/back mirror of a car whose refined true pose scores
    # lower; the fit from the mirror cannot get there, a start 180 degrees away can. Doubles the
    # fits. Off in the paper's recipe; on, with flip_margin 0.003, in cpu_config
    # (docs/decisions/003-flip-start-margin.md).
    flip_start: bool = setting(False, BOOL)
    # How much lower (in reconstruction loss, 1 - mean score) a flip start's final loss must be
    # than the chosen start's for the flip to win; 0: the lower loss wins. The model prefers the
    # mirror of some aeroplanes by a few thousandths, so with no margin the flip
    # start loses about as many right poses as it wins back; the search's own pick carries the
    # coarse evidence, which the margin keeps unless the flip is clearly better.
    flip_margin: float = setting(0.0, NON_NEGATIVE_NUMBER)
    steps: int = setting(300, NON_NEGATIVE_INT)
    lr: float = setting(0.05, POSITIVE_NUMBER)
    betas: tuple[float, float] = setting((0.4, 0.6), BETAS)  # NeMo's inference Adam
    lr_decay: float = setting(0.2, POSITIVE_NUMBER)  # multiply the learning rate by this at every third of the steps
    # Convergence stop (ntdm.inference.fit.converged): a fit ends early when the mean loss of its
    # last `converge_window` steps is less than `converge_tol` below that of the window before;
    # converge_window = 0 always runs `steps` (docs/decisions/025-adam-steps-and-convergence-stop.md).
    converge_window: int = setting(10, NON_NEGATIVE_INT)
    converge_tol: float = setting(1e-3, NON_NEGATIVE_NUMBER)
    optimize_principal: bool = setting(False, BOOL)  # principal-point offset (feature-map pixels)
    fix_shape: bool = setting(False, BOOL)  # the paper's "fix shape" ablation: z = average latent, not optimised
    # Keep z on the probability simplex (non-negative weights of the training CADs' one-hot
    # latents, summing to 1) after every Adam step: the shape stays inside the span the shape
    # model was fitted on instead of extrapolating past it. False: z is free (the paper).
    latent_simplex: bool = setting(False, BOOL)
    optimize_scale: bool = setting(True, BOOL)  # instance scale s' (per axis, optimised in log space)
    # Size prior: Adam minimises loss + size_prior * (log(d / distance)^2 + mean(log s'^2)).
    # Eq. 6 never charges a larger silhouette (an object pixel scores max(f.F', c) >= c), so
    # distance and instance scale drift to cover occluders and background; NeMo's crops put
    # every object at distance 5 and the shape model carries the category's size. The
    # reported loss (classification) stays the reconstruction loss. 0 = the paper; cpu_config's
    # 0.2: docs/decisions/004-size-prior.md
    size_prior: float = setting(0.0, NON_NEGATIVE_NUMBER)
    # ---- loss ----
    # "max": FG/BG per pixel (paper Eq. 6); "fg-only": the paper's w/o-BG ablation (object pixels
    # score f.F', nothing else scores); "plain": object pixels all FG, the clutter term kept off
    # the object (ntdm.inference.objective)
    loss_mode: str = setting("max", ONE_OF(LOSS_MODES))
    # beta: the normalised bank mean (NeMo's inference), or per pixel the best-matching bank entry.
    # "mean" is the default: with "max" the best of ~500 background features beats the texture on
    # most object pixels even at the true pose, which flattens the loss over poses
    # (docs/decisions/006-clutter-bank-mean.md).
    clutter: str = setting("mean", ONE_OF(CLUTTER_MODES))
    # What a pixel of the projected object costs when the background explains it better than the
    # texture (the "max" rule's BG pixels inside the object score c - covered_bg_cost instead of c;
    # ntdm.inference.objective): 0 is the paper's Eq. 6, under which covering clutter is free.
    covered_bg_cost: float = setting(0.0, NON_NEGATIVE_NUMBER)
    # ---- classification ----
    # The covered-background cost under which categories are compared (the pruning after the
    # search, the coverage cost and the shared-pose rule; ntdm.inference.pipeline.infer_image),
    # while the fits minimise covered_bg_cost's objective: a class decision may charge the
    # coverage that the image does not support more than a pose fit, which also pays for the
    # true object's occluded parts. None: covered_bg_cost (0.6 bought no class under shift without
    # costing pose: docs/decisions/037-class-decisions-under-shift.md).
    class_bg_cost: float | None = setting(None, OPTIONAL_NON_NEGATIVE_NUMBER)
    prune_top: int | None = setting(None, OPTIONAL_POSITIVE_INT)  # fit only the categories with the best initial losses
    # "separate": the class whose own fit (pose and shape) ends with the lowest reconstruction
    # loss; "shared-pose": the paper's rule, every class's mesh (average latent, scale 1) scored
    # under the best fit's camera, lowest loss wins. Both are computed and reported; this picks
    # the result's `category` (ntdm.inference.pipeline.infer_image).
    classify: str = setting("separate", ONE_OF(CLASSIFY_MODES))
    # Charge each category, when categories are compared (the pruning after the search and the
    # choice among the fitted ones), the chance gain of the pixels it covers
    # (ntdm.inference.coverage): Eq. 6 pays a covered clutter pixel max(f.F' - c, 0) >= 0, so a
    # bulkier model wins under occlusion. The fits themselves are unchanged. "max" loss mode only.
    # On in cpu_config: docs/decisions/005-coverage-cost.md
    coverage_cost: bool = setting(False, BOOL)
    # ---- features ----
    # Stride of the compared feature map: None = the backbone's (8), or 4 / 2 by upsampling its
    # features bilinearly (4x / 16x the pixels to render, for little gain in pose: not the
    # default; docs/decisions/021-demo-feature-channels.md).
    feature_stride: int | None = setting(None, OPTIONAL_POSITIVE_INT)
    # ---- renderer ----
    renderer_settings: dict = setting(default_factory=dict, check=Check(lambda v: isinstance(v, dict), "a dict"))

    @property
    def latents_per_image(self) -> bool:
        """Whether each image draws its own start latents (random, no pool, shapes not fixed):
        search maps rendered once cannot serve them, so the search renders directly."""
        return self.latent_init == "random" and not self.fix_shape and self.random_pool == 0

    def validate(self) -> None:
        for name in ("covered_bg_cost", "class_bg_cost"):
            if getattr(self, name) and self.loss_mode != "max":
                raise ValueError(f"InferenceConfig.{name}: only the 'max' loss mode charges covered "
                                 f"background, got loss_mode {self.loss_mode!r}")

    def class_config(self) -> "InferenceConfig":
        """The settings categories are compared under: this config with ``class_bg_cost`` as its
        covered-background cost (this config itself when that is None or the same)."""
        if self.class_bg_cost is None or self.class_bg_cost == self.covered_bg_cost:
            return self
        return replace(self, covered_bg_cost=self.class_bg_cost)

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
    """The CPU default of ``ntdm infer``, the demo and the Python API alike: the paper's recipe
    with these changes, each chosen by a measurement on the demo's model (the numbers are in the
    decision records):

    - 30 Adam steps instead of 300, with the convergence stop
      (``docs/decisions/025-adam-steps-and-convergence-stop.md``);
    - a finer grid of 24 azimuths (15 instead of 30 degrees apart; 288 poses) and only the
      category with the best initial loss fitted
      (``docs/decisions/008-demo-search-grid-and-prune-top.md``); the search is read from
      pre-rendered maps, so the finer grid costs next to nothing and the single fit halves the
      time (``docs/decisions/034-one-fast-default.md``);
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
    return replace(InferenceConfig(steps=30, n_azimuth=24, prune_top=1, init_batch=48, size_prior=0.2,
                                   coverage_cost=True, flip_start=True, flip_margin=0.003, covered_bg_cost=0.3,
                                   classify="shared-pose"), **overrides)

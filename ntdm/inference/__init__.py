"""Render-and-compare inference: from an image to pose, shape, masks and the category.

The path of data (one image; :func:`infer_image`):

1. unit backbone features of the image (:func:`extract_features`) and the per-pixel clutter score
   of the background bank -> a :class:`Target` (:mod:`ntdm.inference.objective`);
2. the initial search over the pose grid x start latents (:mod:`ntdm.inference.init_grid`),
   scored from pre-rendered maps (:mod:`ntdm.inference.search_maps`, the default) or by direct
   renders (:func:`initial_search`), with the one :class:`Objective` that every stage uses; the
   cached search's best hypotheses re-scored as the direct search scores them (:func:`rerank_search`);
3. Adam on camera pose, latent and instance scale for the best starts of every candidate class,
   batched, with a convergence stop (:func:`optimize_many`, :mod:`ntdm.inference.fit`);
4. the class by the lowest loss (``--classify separate``) or by every class's mesh under the best
   fit's pose (``shared-pose``), and the masks of the best fit (:class:`ImageResult`).

:func:`infer_dataset` runs it over a data folder with resume and shards; settings are an
:class:`InferenceConfig` (:func:`cpu_config` for this repository's CPU defaults).
"""
from ntdm.inference.batch import infer_dataset, load_models, parse_shard
from ntdm.inference.config import LOSS_MODES, InferenceConfig, cpu_config
from ntdm.inference.fit import (
    CategoryFit,
    FitProblem,
    FitTrace,
    Hypothesis,
    converged,
    fit_categories,
    fit_category,
    initial_search,
    optimize,
    optimize_many,
    rerank_search,
    score_hypotheses,
    search_from_maps,
    shared_pose_losses,
    starting_points,
)
from ntdm.inference.init_grid import initial_latents, pose_grid, search_latents
from ntdm.inference.objective import LossParts, Objective, Target, augment_texture, clutter_scores
from ntdm.inference.pipeline import ImageResult, Renderers, check_image, extract_features, infer_image
from ntdm.inference.search_maps import SearchMaps, SearchMapStore, render_search_maps, score_search_maps

__all__ = [
    "LOSS_MODES",
    "CategoryFit",
    "FitProblem",
    "FitTrace",
    "Hypothesis",
    "ImageResult",
    "InferenceConfig",
    "LossParts",
    "Objective",
    "Renderers",
    "SearchMapStore",
    "SearchMaps",
    "Target",
    "augment_texture",
    "check_image",
    "clutter_scores",
    "converged",
    "cpu_config",
    "extract_features",
    "fit_categories",
    "fit_category",
    "infer_dataset",
    "infer_image",
    "initial_latents",
    "initial_search",
    "load_models",
    "optimize",
    "optimize_many",
    "parse_shard",
    "pose_grid",
    "render_search_maps",
    "rerank_search",
    "score_hypotheses",
    "score_search_maps",
    "search_from_maps",
    "search_latents",
    "shared_pose_losses",
    "starting_points",
]

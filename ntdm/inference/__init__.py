"""Render-and-compare inference: from an image to pose, shape, masks and the category.

The path of data (one image; :func:`infer_image`, ``pipeline``):

1. unit backbone features of the image (:func:`extract_features`) and the per-pixel clutter score
   of the background bank -> a :class:`Target` (``objective``, with the one :class:`Objective`
   that every stage uses);
2. the initial search over the pose grid x start latents (``init_grid``, ``search``), scored
   from pre-rendered maps (``search_maps``, kept by ``map_store``; the default) or by direct
   renders (:func:`initial_search`); the cached search's best hypotheses re-scored as the direct
   search scores them (:func:`rerank_search`);
3. Adam on camera pose, latent and instance scale for the best starts of every candidate class,
   batched, with a convergence stop (:func:`optimize_many`, :func:`fit_categories`, ``fit``);
4. the choice among a category's starts and the class, by the lowest loss (``--classify
   separate``) or by every class's mesh under the best fit's pose (``shared-pose``; ``choice``),
   and the masks of the best fit (:class:`ImageResult`).

:func:`infer_dataset` (``batch``; ``workers`` for several processes) runs it over a data folder
with resume and shards, on the models and renderers that ``models`` loads; settings are an
:class:`InferenceConfig` (``config``; :func:`cpu_config` for this repository's CPU defaults).
Imports run one way (each module imports only those before it): objective, config, init_grid,
search_maps, map_store, models, search, choice, fit, coverage, pipeline, workers, batch.
"""
from ntdm.inference.batch import infer_dataset, parse_shard
from ntdm.inference.choice import StartOutcome, chosen_start, shared_pose_losses
from ntdm.inference.config import LOSS_MODES, InferenceConfig, cpu_config
from ntdm.inference.fit import (
    CategoryFit,
    FitProblem,
    FitTrace,
    Hypothesis,
    converged,
    fit_categories,
    optimize_many,
)
from ntdm.inference.init_grid import initial_latents, pose_grid, search_latents
from ntdm.inference.map_store import SearchMapStore
from ntdm.inference.models import Renderers, load_models, renderers_for
from ntdm.inference.objective import LossParts, Objective, Target, augment_texture, clutter_scores
from ntdm.inference.pipeline import CategorySearch, ImageResult, check_image, extract_features, infer_image
from ntdm.inference.search import (
    flip_points,
    initial_search,
    rerank_search,
    score_hypotheses,
    search_from_maps,
    starting_points,
)
from ntdm.inference.search_maps import SearchMaps, objective_from_maps, render_search_maps, score_search_maps

__all__ = [
    "LOSS_MODES",
    "CategoryFit",
    "CategorySearch",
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
    "StartOutcome",
    "Target",
    "augment_texture",
    "check_image",
    "chosen_start",
    "clutter_scores",
    "converged",
    "cpu_config",
    "extract_features",
    "fit_categories",
    "flip_points",
    "infer_dataset",
    "infer_image",
    "initial_latents",
    "initial_search",
    "load_models",
    "objective_from_maps",
    "optimize_many",
    "parse_shard",
    "pose_grid",
    "render_search_maps",
    "renderers_for",
    "rerank_search",
    "score_hypotheses",
    "score_search_maps",
    "search_from_maps",
    "search_latents",
    "shared_pose_losses",
    "starting_points",
]

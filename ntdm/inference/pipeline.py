"""One image in, everything out: features -> per-category fits -> class, pose, shape, masks.

:func:`infer_image` runs the initial search of every candidate category, optionally prunes to
the ``cfg.prune_top`` categories with the best initial loss (the fast first pass) and fits the
rest. The best fit is the one with the lowest final reconstruction loss; its pose, shape and
masks are the image's prediction. Two classification rules are computed (``cfg.classify``
picks the reported ``category``): ``separate``, the best fit's category (each category scored
at its own fitted pose and shape), and ``shared-pose`` (paper Sec. 3.4: "the reconstruction
loss with the neural textured meshes of all classes under the predicted parameters"), every
candidate category's mesh at its average latent and scale 1 under the best fit's camera
(:func:`~ntdm.inference.choice.shared_pose_losses`). The pose, shape and masks stay the best fit's
whichever rule names the class. Masks: the amodal mask is the projected mesh at full image
resolution (pixel centre coverage), the visible mask its foreground pixels (FG at feature
resolution, upsampled bilinearly), the occlusion mask ``amodal & ~visible``.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor

from ntdm.camera import Camera, pose_rotation
from ntdm.features.backbone import upsample_features
from ntdm.inference.choice import shared_pose_losses
from ntdm.inference.config import InferenceConfig
from ntdm.inference.coverage import best_hypothesis_cost
from ntdm.inference.fit import CategoryFit, fit_categories
from ntdm.inference.init_grid import pose_grid, search_latents
from ntdm.inference.models import Renderers
from ntdm.inference.objective import Target, augment_texture
from ntdm.inference.search import Search, initial_search, rerank_search, score_hypotheses, search_from_maps
from ntdm.renderer import GBuffer, Renderer

MIN_FEATURE_SIZE = 4  # feature-map pixels per side below which render-and-compare is meaningless
PIXEL_TOLERANCE = 1e-3  # how far outside [0, 1] a float pixel may stray (resampling overshoot)


@dataclass
class CategorySearch:
    """One candidate category's initial search on an image."""

    init_loss: float  # best initial-search loss
    how: str  # "cached" (pre-rendered maps) or "direct"
    time_s: float  # seconds of the search (a first image also renders the maps)
    # coverage cost added to its losses when categories were compared (InferenceConfig.coverage_cost;
    # ntdm.inference.coverage), None when none was charged (off, or a loss mode other than "max")
    coverage_cost: float | None = None


@dataclass
class ImageResult:
    """Everything inference says about one image; masks [H, W] bool at image resolution."""

    category: str  # the predicted class by ``cfg.classify`` (category_separate or category_shared_pose)
    camera: Camera  # the fitted camera at image resolution
    R: Tensor  # [3, 3] object-to-camera rotation Rz(theta) Rx(-(pi/2 - e)) Rz(-a)
    T: Tensor  # [3] the object origin in camera space, -R C
    amodal_mask: Tensor
    visible_mask: Tensor
    occlusion_mask: Tensor
    gbuffer: GBuffer  # of the fitted mesh at image resolution (uv fragment for the exports)
    searches: dict[str, CategorySearch]  # every candidate category's search, in the candidates' order
    fits: dict[str, CategoryFit]  # every fitted category (those not pruned), best initial loss first
    pruned: list[str] = field(default_factory=list)  # categories dropped after the first pass
    time_s: float = 0.0
    feature_time_s: float = 0.0
    classify: str = "separate"  # the rule that gave ``category``
    category_separate: str = ""  # the best fit's category
    category_shared_pose: str = ""  # lowest loss under the best fit's camera
    shared_pose_losses: dict[str, float] = field(default_factory=dict)  # every candidate under that camera

    @property
    def fit(self) -> CategoryFit:
        """The best fit (lowest final loss, coverage cost included when charged): its category is
        ``category_separate``, and its pose, shape and masks are the image's prediction."""
        return self.fits[self.category_separate]

    def categories_record(self) -> dict:
        """The per-category fields of the result JSON (ntdm.export.results.JSON_FIELDS)."""
        costs = {c: s.coverage_cost for c, s in self.searches.items()}
        return {
            "losses": {c: f.loss for c, f in self.fits.items()},
            "init_losses": {c: s.init_loss for c, s in self.searches.items()},
            **({"coverage_costs": costs} if None not in costs.values() else {}),
            "pruned": self.pruned,
            "steps_used": {c: f.steps for c, f in self.fits.items()},
            "skipped_steps": {c: f.skipped_steps for c, f in self.fits.items()},
            "starts": {c: [asdict(o) for o in f.starts] for c, f in self.fits.items()},
            "search": {c: s.how for c, s in self.searches.items()},
            "search_time_s": {c: s.time_s for c, s in self.searches.items()},
        }

    def classification_record(self) -> dict:
        """The classification fields of the result JSON (ntdm.export.results)."""
        return {"classify": self.classify, "category_separate": self.category_separate,
                "category_shared_pose": self.category_shared_pose, "shared_pose_losses": self.shared_pose_losses}


def check_image(image, stride: int, name: str = "image") -> None:
    """Raise ValueError unless ``image`` is a float [3, H, W] tensor big enough for the stride."""
    if not isinstance(image, Tensor) or image.dim() != 3 or image.shape[0] != 3:
        raise ValueError(f"{name}: expected a float tensor [3, H, W], got {getattr(image, 'shape', type(image))}")
    if not image.is_floating_point():
        raise ValueError(f"{name}: expected floating-point pixels in [0, 1], got {image.dtype}")
    if not bool(torch.isfinite(image).all()):
        raise ValueError(f"{name}: expected finite pixel values in [0, 1], "
                         f"got {int((~torch.isfinite(image)).sum())} NaN or inf pixel value(s)")
    lo, hi = float(image.min()), float(image.max())
    if lo < -PIXEL_TOLERANCE or hi > 1.0 + PIXEL_TOLERANCE:
        raise ValueError(f"{name}: expected pixel values in [0, 1], got range [{lo:.4g}, {hi:.4g}]"
                         + (" (0-255 values? divide by 255)" if hi > 1.5 else ""))
    H, W = image.shape[1:]
    need = MIN_FEATURE_SIZE * stride
    if H < need or W < need:
        raise ValueError(f"{name}: {H}x{W} pixels is too small for the feature stride {stride}: "
                         f"need at least {need}x{need} ({MIN_FEATURE_SIZE} feature pixels per side)")


def extract_features(backbone: torch.nn.Module, image: Tensor, stride: int, upsample: int = 1) -> Tensor:
    """Unit image features [d, ceil(H/stride) * upsample, ceil(W/stride) * upsample] of an image
    [3, H, W] in [0, 1]; ``upsample > 1`` interpolates the backbone's map bilinearly (as training's
    ``fragment_stride``: :func:`~ntdm.features.backbone.upsample_features`) and renormalises it."""
    check_image(image, stride)
    with torch.no_grad():
        f = backbone(image[None])
        if upsample > 1:
            f = F.normalize(upsample_features(f, upsample), dim=1)
        return f[0].detach()


def inference_stride(trained, cfg: InferenceConfig) -> int:
    """The stride of the feature map render-and-compare works at: ``cfg.feature_stride``, or by
    default the backbone's own."""
    net = int(trained.stride)
    s = int(cfg.feature_stride or net)
    if s < 1 or net % s:
        raise ValueError(f"feature_stride: expected a divisor of the backbone stride {net}, got {s}")
    return s


def feature_camera(camera: Camera, feature_map: Tensor, stride: int) -> Camera:
    """The image camera scaled by 1/stride, sized like the feature map (which rounds up)."""
    from dataclasses import replace

    return replace(camera.scaled(1.0 / stride), height=feature_map.shape[1], width=feature_map.shape[2])


def _search(renderers: Renderers, renderer: Renderer, model, texture: Tensor, target: Target, cam_f: Camera,
            cfg: InferenceConfig, generator, search_dir, category: str) -> tuple[Search, str]:
    """One category's initial search, from pre-rendered maps or direct; and which it was."""
    if cfg.search == "direct" or cfg.latents_per_image:
        return initial_search(renderer, model, augment_texture(texture), target, cam_f, cfg, generator), "direct"
    poses, latents = _maps_request(model, cfg, generator)
    return _search_from_store(renderers, renderer, model, texture, target, cam_f, cfg, search_dir, category, poses,
                              latents), "cached"


def _search_from_store(renderers: Renderers, renderer: Renderer, model, texture: Tensor, target: Target,
                       cam_f: Camera, cfg: InferenceConfig, search_dir, category: str, poses: Tensor,
                       latents: Tensor) -> Search:
    """The cached search over (poses [P, 3], latents [k, K]): the store's maps (found or rendered)
    scored under ``cfg``, then its best hypotheses re-ranked by rendering them."""
    maps = renderers.search_store(cfg, search_dir).get(category, model, texture, cam_f, poses, latents, cfg.distance)
    found = search_from_maps(maps, target, cam_f, cfg)
    return rerank_search(renderer, model, augment_texture(texture), target, cam_f, cfg, found)


def _rescored_search(renderers: Renderers, renderer: Renderer, model, texture: Tensor, target: Target, cam_f: Camera,
                     cfg: InferenceConfig, search_dir, category: str, search: Search, how: str) -> Search:
    """A category's search (losses [P, k], poses [P, 3], latents [k, K]) with its hypotheses
    scored under ``cfg`` instead: from the same maps (``how == "cached"``), else rendered."""
    losses, poses, latents = search
    if how == "cached":
        return _search_from_store(renderers, renderer, model, texture, target, cam_f, cfg, search_dir, category,
                                  poses, latents)
    every = torch.arange(losses.numel(), device=losses.device)
    scored = score_hypotheses(renderer, model, augment_texture(texture), target, cam_f, cfg, poses, latents, every)
    return scored.reshape(losses.shape), poses, latents


def _maps_request(model, cfg: InferenceConfig, generator=None) -> tuple[Tensor, Tensor]:
    """The (poses [P, 3], start latents [k, K]) a category's search maps are rendered for."""
    return torch.stack(pose_grid(cfg), -1), search_latents(model, cfg, generator)


def _candidates(trained, shapes: dict, categories: list[str] | None) -> list[str]:
    """The categories an image is inferred over: ``categories``, or every one that has both a
    shape model and a trained texture; ValueError naming any without both."""
    cats = categories or [c for c in trained.categories if c in shapes and c in trained.textures]
    missing = [c for c in cats if c not in shapes or c not in trained.textures]
    if missing or not cats:
        raise ValueError(f"categories {missing or cats}: need both a shape model and a trained texture; "
                         f"shapes have {sorted(shapes)}, textures {sorted(trained.textures)}")
    return cats


def _feature_map(image: Tensor, camera: Camera, trained, cfg: InferenceConfig) -> tuple[Tensor, Camera, int]:
    """(the unit feature map render-and-compare works on, its camera, its stride) of ``image``
    with its intrinsic ``camera``, both moved to the trained model's device (ntdm.device: one
    device per process)."""
    device = trained.background.device
    image, camera = image.to(device), camera.to(device)
    stride = inference_stride(trained, cfg)
    fmap = extract_features(trained.backbone, image, int(trained.stride), int(trained.stride) // stride)
    return fmap, feature_camera(camera, fmap, stride), stride


def prepare_search_maps(image: Tensor, camera: Camera, trained, shapes: dict, renderers: Renderers,
                        cfg: InferenceConfig, categories: list[str] | None = None, search_dir=None,
                        render: bool = True) -> list[str]:
    """The categories whose search maps for images of this one's geometry were neither in
    memory nor on disk, in order; with ``render``, rendered now (and saved under ``search_dir``),
    as :func:`infer_image` would on first use. So that several processes can render the maps of
    different categories side by side before their images need them (ntdm.inference.workers).
    The maps' samples follow from their content key alone, so which process renders them changes
    no result. Only deterministic start latents (not ``latent_init="random"``, whose draw is the
    image's) with the cached search: otherwise nothing is prepared and ``[]`` returned.

    Args: as :func:`infer_image`'s (``image`` [3, H, W] in [0, 1] with its intrinsic ``camera``).
    """
    if cfg.search != "cached" or cfg.latents_per_image or (cfg.latent_init == "random" and not cfg.fix_shape):
        return []
    _, cam_f, _ = _feature_map(image, camera, trained, cfg)
    store = renderers.search_store(cfg, search_dir)
    missing = []
    for c in _candidates(trained, shapes, categories):
        model, texture = shapes[c], trained.textures[c].float()
        request = (c, model, texture, cam_f, *_maps_request(model, cfg), cfg.distance)
        if not store.has(*request):
            missing.append(c)
            if render:
                store.get(*request)
    return missing


def image_masks(renderer: Renderer, fit: CategoryFit, model, camera: Camera,
                stride: int) -> tuple[Tensor, Tensor, Tensor, GBuffer]:
    """(amodal, visible, occlusion) [H, W] bool at the resolution of ``camera``, and the G-buffer."""
    with torch.no_grad():
        gb = renderer.gbuffer(fit.verts, model.faces, model.template, camera)
    amodal = gb.hit.bool()
    fg = fit.foreground.float()[None, None]
    up = F.interpolate(fg, scale_factor=stride, mode="bilinear", align_corners=False)[0, 0]
    up = up[: camera.height, : camera.width]
    visible = amodal & (up > 0.5)
    return amodal, visible, amodal & ~visible, gb


def infer_image(image: Tensor, camera: Camera, trained, shapes: dict, renderers: Renderers,
                cfg: InferenceConfig, categories: list[str] | None = None,
                generator: torch.Generator | None = None, search_dir=None) -> ImageResult:
    """Render-and-compare inference on one image [3, H, W] with its (intrinsic) ``camera``.

    ``trained``: an ntdm.training TrainedModel (backbone, textures, background, stride);
    ``shapes``: {category: DeformableMesh}; ``categories``: the candidates (default: every
    category that has both a texture and a shape model). The camera's angles are ignored; its
    principal point, focal and size define the projection. ``cfg.search="cached"`` scores the
    initial grid against maps kept by ``renderers`` (rendered on first use, and saved under
    ``search_dir`` when given, e.g. beside the trained model).
    """
    if not isinstance(camera, Camera):
        raise ValueError(f"camera: expected an ntdm.camera.Camera, got {type(camera).__name__}")
    check_image(image, int(trained.stride))
    if (camera.height, camera.width) != tuple(image.shape[1:]):
        raise ValueError(f"camera: expected the image's size {tuple(image.shape[1:])} (height, width), "
                         f"got {(camera.height, camera.width)}")
    t0 = time.perf_counter()
    fmap, cam_f, stride = _feature_map(image, camera, trained, cfg)
    t_feat = time.perf_counter() - t0
    cats = _candidates(trained, shapes, categories)
    target = Target(fmap, trained.background, cfg.clutter)
    renderer = renderers.get(cam_f.height, cam_f.width)

    searches, init_times, how = {}, {}, {}
    for c in cats:
        t = time.perf_counter()
        searches[c], how[c] = _search(renderers, renderer, shapes[c], trained.textures[c].float(), target, cam_f,
                                      cfg, generator, search_dir, c)
        init_times[c] = time.perf_counter() - t
    init_losses = {c: float(s[0].min()) for c, s in searches.items()}
    # The categories are compared under the class decisions' settings (InferenceConfig.class_bg_cost):
    # the same hypotheses scored again where those differ from what the fits minimise.
    ccfg = cfg.class_config()
    compared = searches if ccfg is cfg else {
        c: _rescored_search(renderers, renderer, shapes[c], trained.textures[c].float(), target, cam_f, ccfg,
                            search_dir, c, searches[c], how[c]) for c in cats}
    # What the categories are compared by: the losses, plus each one's coverage cost if asked for
    # (the cost prices Eq. 6's max rule, so only that loss mode is charged, and recorded).
    charged = cfg.coverage_cost and cfg.loss_mode == "max"
    costs = {c: 0.0 for c in cats}
    if charged:
        costs = {c: best_hypothesis_cost(renderer, shapes[c], trained.textures[c].float(), fmap, target.clutter,
                                         cam_f, compared[c], ccfg.distance, ccfg.covered_bg_cost)[0] for c in cats}
    ranked = sorted(cats, key=lambda c: float(compared[c][0].min()) + costs[c])
    kept = ranked[: cfg.prune_top] if cfg.prune_top else ranked
    renderers.restart_samples()  # the fits' samples do not depend on how the search ran
    fits = fit_categories(renderer, shapes, {c: trained.textures[c].float() for c in kept}, target, cam_f, cfg,
                          {c: searches[c] for c in kept}, init_times)
    best = min(fits, key=lambda c: fits[c].loss + costs[c])
    fit = fits[best]

    h = fit.result
    cam_img = Camera(h.azimuth, h.elevation, h.theta, h.distance, h.principal * stride, camera.height,
                     camera.width, cam_f.focal * stride)
    amodal, visible, occlusion, gb = image_masks(renderers.get(camera.height, camera.width), fit, shapes[best],
                                                 cam_img, stride)
    # After every fit and mask: these renders never move the samples the fits drew (Mitsuba).
    shared = shared_pose_losses(renderer, {c: shapes[c] for c in cats}, {c: trained.textures[c].float() for c in cats},
                                target, h.camera(cam_f.height, cam_f.width, cam_f.focal), ccfg)
    best_shared = min(shared, key=shared.get)
    R = pose_rotation(h.azimuth, h.elevation, h.theta)
    return ImageResult(
        category=best if cfg.classify == "separate" else best_shared, camera=cam_img, R=R,
        T=-(R @ cam_img.center()), amodal_mask=amodal, visible_mask=visible, occlusion_mask=occlusion, gbuffer=gb,
        searches={c: CategorySearch(init_losses[c], how[c], init_times[c], costs[c] if charged else None)
                  for c in cats},
        fits=fits, pruned=[c for c in ranked if c not in kept],
        time_s=time.perf_counter() - t0, feature_time_s=t_feat, classify=cfg.classify, category_separate=best,
        category_shared_pose=best_shared, shared_pose_losses=shared,
    )

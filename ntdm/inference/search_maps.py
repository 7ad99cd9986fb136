"""The initial search from pre-rendered maps: render the hypothesis grid once per model, score
every image against it with one contraction.

The hypotheses of the initial search (the pose grid times the k start latents at distance 5)
do not depend on the image, so their renderings do not either. :func:`render_search_maps`
renders, for one category model and one feature-map geometry (size, focal, principal point),
every hypothesis ``h`` with the plain texture ``Theta`` and a zero background:

    G_h = alpha_h * F'_h   [C, H, W]   (pixel-averaged features, zero off the object)
    A_h = alpha_h          [H, W]      (coverage)

and :func:`score_search_maps` turns them into the losses of the direct search, by the per-pixel
rule of the loss mode (ntdm.inference.objective.PixelRule, the one the renderers compose in the
direct search). For a pixel with image feature ``f`` and clutter score ``c`` the renderers'
similarity is ``alpha * max(f.F', c) + (1 - alpha) * c`` (mode ``max``),
``alpha * f.F' + (1 - alpha) * c`` (``plain``) or ``alpha * f.F'`` (``fg-only``: ``c = 0``).
Since ``alpha >= 0``, ``alpha * max(f.F', c) = max(f.G, alpha * c)``, so

    score = max(f.G, A c) + (1 - A) c   (max)    f.G + (1 - A) c   (plain)    f.G   (fg-only)
    loss  = 1 - mean over the H*W pixels of score

and all hypotheses are scored at once (a product and a sum over the channels). The objective's
other terms are added by ntdm.inference.objective.Objective.score_maps. This equals the
direct search exactly for the raster backend (whose similarity is that composite per sample). The
Mitsuba backend's similarity averages ``max(f.F'_s, c)`` over the samples ``s`` of a pixel, which
is at least ``max`` of the average: the two agree wherever a pixel's samples agree on the
FG/BG decision and differ at the few pixels where they do not (the tests bound the difference
and check that the chosen hypothesis is the same).

Principal point. The maps are rendered on a canvas ``margin`` feature pixels larger on every
side. An image whose principal point lies within ``margin`` pixels of the maps' (in both axes)
reads the window shifted by the difference (bilinear for a fractional shift, NeMo's
``align_no_centered``); farther, the maps cannot serve it and :class:`SearchMapStore` says so
(the caller then runs the direct search).

Storage. ``dtype=float16`` halves the memory (the paper's size: 864 hypotheses x 128 channels x
88 x 108 pixels = 2.1 GB per category); scores are accumulated in float32 in chunks of
``chunk`` hypotheses so the working memory stays bounded. On disk, maps live under
``DIR/{category}-{key}/`` (``G.npy``, ``A.npy`` memory-mapped, ``meta.json``); ``key`` is a
content hash of everything they depend on (the mesh vertices of every start latent, faces,
template, texture, poses, distance, geometry, margin, dtype, backend, renderer settings and the
package version), so a changed model never reads stale maps; ``meta.json`` also holds the code
version (ntdm.fingerprint.code_version), and maps of other code are rendered again. (The code
version is not in the key, which seeds the maps' samples: an unrelated edit must not change them.)
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from ntdm.camera import Camera
from ntdm.fingerprint import code_version
from ntdm.inference.objective import PixelRule, pixel_rule
from ntdm.io import replace_atomically, to_list, to_numpy
from ntdm.renderer import Renderer, TensorStamp, torch_threads_for

FORMAT_VERSION = 1
DTYPES = {"float16": torch.float16, "float32": torch.float32}


@dataclass(eq=False)  # identity: two map sets are never "equal" by their tensors
class SearchMaps:
    """Pre-rendered hypotheses of one category model on one feature-map geometry.

    G [N, C, H + 2m, W + 2m] and A [N, H + 2m, W + 2m] (torch, or numpy memory maps from disk),
    hypothesis ``n = pose * k + latent``; poses [P, 3] (azimuth, elevation, theta), latents [k, K].
    """

    G: object
    A: object
    poses: Tensor
    latents: Tensor
    height: int  # the feature map's size the maps serve (without the margin)
    width: int
    focal: float
    principal: tuple[float, float]  # (px, py) of the feature map the maps were rendered for
    margin: int
    key: str

    @property
    def n_hypotheses(self) -> int:
        return int(self.G.shape[0])

    def offset_to(self, principal: Tensor) -> tuple[float, float]:
        """(dx, dy): how far ``principal`` [2] lies from the maps' principal point, in pixels."""
        p = [float(x) for x in principal.detach().cpu().reshape(2)]
        return p[0] - self.principal[0], p[1] - self.principal[1]

    def serves(self, camera: Camera) -> bool:
        """Whether the maps can score a feature map of ``camera``'s geometry."""
        dx, dy = self.offset_to(camera.principal)
        return ((camera.height, camera.width) == (self.height, self.width)
                and abs(float(camera.focal) - self.focal) <= 1e-6 * max(1.0, self.focal)
                and abs(dx) <= self.margin and abs(dy) <= self.margin)


# ---- Rendering ----

def render_search_maps(renderer: Renderer, model, texture: Tensor, camera: Camera, poses: Tensor,
                       latents: Tensor, distance: float, margin: int, batch: int = 48,
                       dtype: str = "float16", key: str = "") -> SearchMaps:
    """Render every (pose, latent) hypothesis of one model: G and A of the module docstring.

    ``renderer`` must render ``(H + 2 margin) x (W + 2 margin)`` pixels, ``camera`` is the
    feature map's (size H x W; its angles are ignored), ``texture`` the plain [b, q, q, C]
    texture, poses [P, 3], latents [k, K]; ``batch`` hypotheses per renderer call.
    """
    H, W = camera.height + 2 * margin, camera.width + 2 * margin
    if (renderer.height, renderer.width) != (H, W):
        raise ValueError(f"renderer: expected {H}x{W} pixels (the feature map plus a margin of {margin}), "
                         f"got {renderer.height}x{renderer.width}")
    P, k = poses.shape[0], latents.shape[0]
    C = texture.shape[-1]
    dev = texture.device
    principal = camera.principal.detach().reshape(2).to(dev) + margin
    poses, latents = poses.to(dev), latents.to(dev)
    zero = torch.zeros(C, dtype=texture.dtype, device=dev)
    # The maps live in host memory (and go to disk), whatever device renders them.
    G = torch.empty(P * k, C, H, W, dtype=DTYPES[dtype], device="cpu")
    A = torch.empty(P * k, H, W, dtype=DTYPES[dtype], device="cpu")
    with torch.no_grad(), torch_threads_for(renderer):
        verts_k = model(latents, torch.ones(k, 3, device=dev))  # [k, V, 3]
        pose_idx = torch.arange(P, device=dev).repeat_interleave(k)  # they index poses, latents on dev
        lat_idx = torch.arange(k, device=dev).repeat(P)
        for start in range(0, P * k, batch):
            sl = slice(start, min(start + batch, P * k))
            pi, li = pose_idx[sl], lat_idx[sl]
            n = pi.shape[0]
            cam = Camera(poses[pi, 0], poses[pi, 1], poses[pi, 2], torch.full((n,), float(distance), device=dev),
                         principal.expand(n, 2), H, W, camera.focal)
            out = renderer.render(verts_k[li], model.faces, model.template, texture, cam, zero)
            G[sl] = out.features.reshape(n, C, H, W).to("cpu", G.dtype)  # maps live in host memory / on disk
            A[sl] = out.mask.reshape(n, H, W).to("cpu", A.dtype)
    p = tuple(float(x) for x in camera.principal.detach().cpu().reshape(2))
    return SearchMaps(G, A, poses.cpu(), latents.cpu(), camera.height, camera.width, float(camera.focal),
                      p, int(margin), key)


# ---- Scoring ----

def _window(x, maps: SearchMaps, dx: float, dy: float) -> Tensor:
    """The H x W window of canvas maps x [n, c, H + 2m, W + 2m] (a tensor of any float dtype, or
    a numpy array / memory map) seen by an image whose principal point is (dx, dy) pixels from
    the maps': pixel (i, j) of the image reads canvas (i + m - dy, j + m - dx); bilinear between
    canvas pixels, zero outside. Returns float32; an integer shift slices before it converts,
    so only the window is read."""
    m, H, W = maps.margin, maps.height, maps.width
    ix, iy = round(dx), round(dy)
    if abs(dx - ix) < 1e-6 and abs(dy - iy) < 1e-6:
        return _float(x[..., m - iy: m - iy + H, m - ix: m - ix + W])
    x = _float(x)
    Hc, Wc = x.shape[-2:]
    # grid_sample (align_corners=False) addresses pixel centres at (2 j + 1) / Wc - 1.
    cols = (torch.arange(W, dtype=torch.float32, device=x.device) + m - dx + 0.5) * (2.0 / Wc) - 1.0
    rows = (torch.arange(H, dtype=torch.float32, device=x.device) + m - dy + 0.5) * (2.0 / Hc) - 1.0
    gy, gx = torch.meshgrid(rows, cols, indexing="ij")
    grid = torch.stack([gx, gy], -1).expand(x.shape[0], H, W, 2)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def _float(x) -> Tensor:
    """A float32 tensor of a tensor or a (read-only, memory-mapped) numpy array."""
    return x.float() if isinstance(x, Tensor) else torch.from_numpy(np.array(x, dtype=np.float32))


def score_search_maps(maps: SearchMaps, feature_map: Tensor, clutter: Tensor, principal: Tensor,
                      loss_mode: str | PixelRule = "max", chunk: int = 64) -> Tensor:
    """Reconstruction losses [P, k] of every hypothesis for an image: feature_map [C, H, W] (unit
    features), clutter [H, W] (its per-pixel background score), principal [2] its feature-map
    principal point (within ``maps.margin`` of the maps'); ``loss_mode`` a mode name of
    ntdm.inference.objective.PIXEL_RULES or its PixelRule. See the module docstring."""
    rule = loss_mode if isinstance(loss_mode, PixelRule) else pixel_rule(loss_mode)
    C = int(maps.G.shape[1])
    if tuple(feature_map.shape) != (C, maps.height, maps.width):
        raise ValueError(f"feature_map: expected shape {(C, maps.height, maps.width)} of the search maps, "
                         f"got {tuple(feature_map.shape)}")
    dx, dy = maps.offset_to(principal)
    if abs(dx) > maps.margin or abs(dy) > maps.margin:
        raise ValueError(f"principal: {float(dx):.2f}, {float(dy):.2f} px from the search maps' exceeds their "
                         f"margin of {maps.margin} px")
    f = feature_map.detach().float()  # scored on the feature map's device, chunk by chunk
    c = clutter.detach().float().to(f.device)
    N = maps.n_hypotheses
    losses = torch.empty(N, device="cpu")  # gathered on the CPU, chunk by chunk
    for start in range(0, N, chunk):
        sl = slice(start, min(start + chunk, N))
        G = _window(maps.G[sl], maps, dx, dy).to(f.device)  # [n, C, H, W]
        A = _window(maps.A[sl][:, None], maps, dx, dy)[:, 0].to(f.device)  # [n, H, W]
        n = G.shape[0]
        # A product and a reduction over C, not einsum("nchw,chw->nhw"), which turns the chunk
        # into per-pixel matrix-vector products: docs/decisions/030-search-maps-product-sum.md
        dots = (G * f).sum(1)
        score = rule.score(dots, A, c)
        losses[sl] = (1.0 - score.reshape(n, -1).mean(1)).cpu()
    return losses.reshape(maps.poses.shape[0], maps.latents.shape[0])


# ---- Keys, disk and the store ----

_HASHES: dict[int, tuple[TensorStamp, str]] = {}  # id(tensor) -> (its stamp, digest)


def tensor_digest(t: Tensor) -> str:
    """sha256 of a tensor's dtype, shape and bytes; memoised per tensor while it is the same,
    unchanged tensor (ntdm.renderer.TensorStamp; a paper-size texture is 235 MB)."""
    hit = _HASHES.get(id(t))
    if hit is not None and hit[0].matches(t):
        return hit[1]
    x = t.detach().cpu().contiguous()
    h = hashlib.sha256(f"{x.dtype}{tuple(x.shape)}".encode())
    h.update(to_numpy(x.reshape(-1).view(torch.uint8)).tobytes() if x.numel() else b"")
    digest = h.hexdigest()
    for k in [k for k, (stamp, _) in _HASHES.items() if stamp.gone]:
        del _HASHES[k]  # entries of tensors that no longer exist
    _HASHES[id(t)] = (TensorStamp(t), digest)
    return digest


def maps_key(backend: str, settings: dict, model, texture: Tensor, camera: Camera, poses: Tensor,
             latents: Tensor, distance: float, margin: int, dtype: str) -> str:
    """Content hash of everything the maps depend on except the principal point (see the module
    docstring): maps of one key differ only in the principal point they were rendered for."""
    from ntdm import __version__

    with torch.no_grad():
        dev = model.template.device
        verts_k = model(latents.to(dev), torch.ones(latents.shape[0], 3, device=dev))
    parts = {
        "format": FORMAT_VERSION, "ntdm": __version__, "backend": backend,
        "settings": json.dumps(settings, sort_keys=True, default=str),
        "verts": tensor_digest(verts_k), "faces": tensor_digest(model.faces),
        "template": tensor_digest(model.template), "texture": tensor_digest(texture),
        "poses": tensor_digest(poses), "latents": tensor_digest(latents), "distance": float(distance),
        "size": [camera.height, camera.width], "focal": float(camera.focal),
        "margin": int(margin), "dtype": dtype,
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:20]


def maps_seed(key: str) -> int:
    """The sample seed the maps of ``key`` are rendered with (Mitsuba)."""
    return int(key[:8], 16) & 0x7FFFFFFF


def principal_tag(principal: tuple[float, float]) -> str:
    """Folder name of the maps rendered for one principal point."""
    return f"p{principal[0]:.4f}_{principal[1]:.4f}"


def save_search_maps(maps: SearchMaps, directory: str | os.PathLike) -> Path:
    """Write ``directory`` (G.npy, A.npy, meta.json) atomically: into a temporary sibling first,
    then renamed, so a killed run never leaves a half-written map set that looks finished."""
    import shutil
    import tempfile

    directory = Path(directory)
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.", dir=directory.parent))
    try:
        np.save(tmp / "G.npy", to_numpy(maps.G))  # a tensor, or the memory map it was loaded as
        np.save(tmp / "A.npy", to_numpy(maps.A))
        meta = {"format": FORMAT_VERSION, "key": maps.key, "poses": to_list(maps.poses),
                "latents": to_list(maps.latents), "height": maps.height, "width": maps.width,
                "focal": maps.focal, "principal": list(maps.principal), "margin": maps.margin,
                "code": code_version()}
        (tmp / "meta.json").write_text(json.dumps(meta) + "\n")
        if directory.exists():
            shutil.rmtree(directory)
        replace_atomically(tmp, directory)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return directory


def load_search_maps(directory: str | os.PathLike, key: str) -> SearchMaps | None:
    """The maps saved in ``directory`` if they are complete and carry ``key``; else None."""
    directory = Path(directory)
    try:
        meta = json.loads((directory / "meta.json").read_text())
        if meta.get("format") != FORMAT_VERSION or meta.get("key") != key or meta.get("code") != code_version():
            return None
        G = np.load(directory / "G.npy", mmap_mode="r")
        A = np.load(directory / "A.npy", mmap_mode="r")
    except (OSError, ValueError, KeyError):
        return None  # missing or damaged: render again
    P, k = len(meta["poses"]), len(meta["latents"])
    if G.shape[0] != P * k or A.shape[0] != P * k:
        return None
    return SearchMaps(G, A, torch.tensor(meta["poses"], dtype=torch.float32),
                      torch.tensor(meta["latents"], dtype=torch.float32), int(meta["height"]),
                      int(meta["width"]), float(meta["focal"]), tuple(meta["principal"]), int(meta["margin"]), key)


class SearchMapStore:
    """Search maps in memory (and on disk under ``directory`` when given), built on first use.

    :meth:`get` returns maps of a (category model, texture, feature-map camera) that serve the
    camera: held in memory, found on disk, or rendered (and saved). Maps rendered for one
    principal point serve every image within ``margin`` feature pixels of it in both axes;
    ``renderers`` is an ntdm.inference.pipeline.Renderers (its backend and settings render the maps).
    Map sets read from disk are loaded into memory up to ``max_bytes_loaded`` bytes each, larger
    ones (the paper's size: 2.1 GB per category) stay memory-mapped and are scored in chunks.
    """

    def __init__(self, renderers, directory: str | os.PathLike | None = None, margin: int = 4,
                 dtype: str = "float16", batch: int = 48, max_in_memory: int = 16,
                 max_bytes_loaded: int = 1 << 30):
        if dtype not in DTYPES:
            raise ValueError(f"search dtype: expected one of {sorted(DTYPES)}, got {dtype!r}")
        if margin < 0:
            raise ValueError(f"search margin: expected >= 0 feature pixels, got {margin}")
        self.renderers = renderers
        self.directory = Path(directory) if directory is not None else None
        self.margin, self.dtype, self.batch = int(margin), dtype, int(batch)
        self.max_in_memory = int(max_in_memory)  # map sets held at once
        self.max_bytes_loaded = int(max_bytes_loaded)  # larger map sets on disk stay memory-mapped
        self._memory: list[SearchMaps] = []  # most recently used last
        self.rendered = 0  # map sets this store rendered (found neither in memory nor on disk)
        self._renderer_cache: dict[tuple[int, int], Renderer] = {}

    def _renderer(self, height: int, width: int) -> Renderer:
        """The store's own renderer of the canvas size: rendering maps never advances the sample
        sequence of the renderers the fits use (a resumed run loads the maps instead)."""
        from ntdm.renderer import make_renderer

        key = (height, width)
        if key not in self._renderer_cache:
            self._renderer_cache[key] = make_renderer(self.renderers.backend, height, width, **self.renderers.settings)
        return self._renderer_cache[key]

    @staticmethod
    def _nearest(candidates: list[SearchMaps], camera: Camera) -> SearchMaps | None:
        ok = [m for m in candidates if m.serves(camera)]
        return min(ok, key=lambda m: max(abs(d) for d in m.offset_to(camera.principal)), default=None)

    def _on_disk(self, folder: Path, key: str) -> list[SearchMaps]:
        if not folder.is_dir():
            return []
        found = (load_search_maps(d, key) for d in sorted(folder.iterdir()) if not d.name.startswith("."))
        return [m for m in found if m is not None]

    def get(self, category: str, model, texture: Tensor, camera: Camera, poses: Tensor, latents: Tensor,
            distance: float) -> SearchMaps:
        key = maps_key(self.renderers.backend, self.renderers.settings, model, texture, camera, poses, latents,
                       distance, self.margin, self.dtype)
        maps = self._nearest([m for m in self._memory if m.key == key], camera)
        folder = self.directory / f"{category}-{key}" if self.directory is not None else None
        if maps is None and folder is not None:
            maps = self._nearest(self._on_disk(folder, key), camera)
        if maps is None:
            r = self._renderer(camera.height + 2 * self.margin, camera.width + 2 * self.margin)
            if hasattr(r, "reseed"):  # the maps' samples follow from their key, not from what ran before
                r.reseed(maps_seed(key))
            maps = render_search_maps(r, model, texture, camera, poses, latents, distance, self.margin,
                                      self.batch, self.dtype, key)
            self.rendered += 1
            if folder is not None:
                save_search_maps(maps, folder / principal_tag(maps.principal))
        elif not isinstance(maps.G, Tensor) and maps.G.nbytes + maps.A.nbytes <= self.max_bytes_loaded:
            # Small enough to hold: read once (scoring memory-mapped maps copies every chunk).
            maps.G, maps.A = torch.from_numpy(np.array(maps.G)), torch.from_numpy(np.array(maps.A))
        if maps in self._memory:
            self._memory.remove(maps)
        self._memory.append(maps)
        del self._memory[: -self.max_in_memory]
        return maps

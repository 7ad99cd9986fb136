"""Where the search maps live: their content key, their folder on disk, and the store that finds
or renders them (:class:`SearchMapStore`).

On disk, maps live under ``DIR/{category}-{key}/{principal tag}/`` (``G.npy``, ``A.npy``
memory-mapped, ``meta.json``), each folder written atomically (ntdm.io.atomic_directory);
``key`` is a content hash of everything they depend on (the mesh vertices of every start
latent, faces, template, texture, poses, distance, geometry, margin, dtype, backend, renderer
settings and the package version), so a changed model never reads stale maps; ``meta.json``
also holds the code version (ntdm.fingerprint.code_version), and maps of other code are rendered
again. (The code version is not in the key, which seeds the maps' samples: an unrelated edit
must not change them.)
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from ntdm.camera import Camera
from ntdm.fingerprint import code_version
from ntdm.inference.search_maps import DTYPES, SearchMaps, render_search_maps
from ntdm.io import atomic_directory, to_list, to_numpy
from ntdm.renderer import Renderer, TensorCache, make_renderer

FORMAT_VERSION = 1

# ---- Keys ----

_DIGESTS = TensorCache(64)  # a tensor's digest while it is the same, unchanged tensor


def tensor_digest(t: Tensor) -> str:
    """sha256 of a tensor's dtype, shape and bytes; memoised per tensor while it is the same,
    unchanged tensor (ntdm.renderer.TensorCache; a paper-size texture is 235 MB)."""
    def make() -> str:
        x = t.detach().cpu().contiguous()
        h = hashlib.sha256(f"{x.dtype}{tuple(x.shape)}".encode())
        h.update(to_numpy(x.reshape(-1).view(torch.uint8)).tobytes() if x.numel() else b"")
        return h.hexdigest()

    return _DIGESTS.get(t, make)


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


# ---- Disk ----

def save_search_maps(maps: SearchMaps, directory: str | os.PathLike) -> Path:
    """Write ``directory`` (G.npy, A.npy, meta.json) atomically (ntdm.io.atomic_directory), so a
    killed run never leaves a half-written map set that looks finished."""
    def write(tmp: Path) -> None:
        np.save(tmp / "G.npy", to_numpy(maps.G))  # a tensor, or the memory map it was loaded as
        np.save(tmp / "A.npy", to_numpy(maps.A))
        meta = {"format": FORMAT_VERSION, "key": maps.key, "poses": to_list(maps.poses),
                "latents": to_list(maps.latents), "height": maps.height, "width": maps.width,
                "focal": maps.focal, "principal": list(maps.principal), "margin": maps.margin,
                "code": code_version()}
        (tmp / "meta.json").write_text(json.dumps(meta) + "\n")

    return atomic_directory(directory, write)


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


# ---- The store ----

class SearchMapStore:
    """Search maps in memory (and on disk under ``directory`` when given), built on first use.

    :meth:`get` returns maps of a (category model, texture, feature-map camera) that serve the
    camera: held in memory, found on disk, or rendered (and saved). Maps rendered for one
    principal point serve every image within ``margin`` feature pixels of it in both axes; they
    are rendered by renderers of ``backend`` with ``settings`` (a dict of its settings' fields),
    the store's own, so that rendering maps never advances the sample sequence of the renderers
    the fits use (a resumed run loads the maps instead).
    Map sets read from disk are loaded into memory up to ``max_bytes_loaded`` bytes each, larger
    ones (the paper's size: 2.1 GB per category) stay memory-mapped and are scored in chunks.
    """

    def __init__(self, backend: str, settings: dict, directory: str | os.PathLike | None = None, margin: int = 4,
                 dtype: str = "float16", batch: int = 48, max_in_memory: int = 16,
                 max_bytes_loaded: int = 1 << 30):
        if dtype not in DTYPES:
            raise ValueError(f"search dtype: expected one of {sorted(DTYPES)}, got {dtype!r}")
        if margin < 0:
            raise ValueError(f"search margin: expected >= 0 feature pixels, got {margin}")
        self.backend, self.settings = backend, dict(settings)
        self.directory = Path(directory) if directory is not None else None
        self.margin, self.dtype, self.batch = int(margin), dtype, int(batch)
        self.max_in_memory = int(max_in_memory)  # map sets held at once
        self.max_bytes_loaded = int(max_bytes_loaded)  # larger map sets on disk stay memory-mapped
        self._memory: list[SearchMaps] = []  # most recently used last
        self.rendered = 0  # map sets this store rendered (found neither in memory nor on disk)
        self._renderer_cache: dict[tuple[int, int], Renderer] = {}

    def _renderer(self, height: int, width: int) -> Renderer:
        """The store's own renderer of the canvas size."""
        key = (height, width)
        if key not in self._renderer_cache:
            self._renderer_cache[key] = make_renderer(self.backend, height, width, **self.settings)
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

    def _find(self, category: str, key: str, camera: Camera) -> tuple[SearchMaps | None, Path | None]:
        """The maps of ``key`` that serve ``camera``, from memory or disk (None: neither has
        them), and their folder (None without a directory)."""
        maps = self._nearest([m for m in self._memory if m.key == key], camera)
        folder = self.directory / f"{category}-{key}" if self.directory is not None else None
        if maps is None and folder is not None:
            maps = self._nearest(self._on_disk(folder, key), camera)
        return maps, folder

    def has(self, category: str, model, texture: Tensor, camera: Camera, poses: Tensor, latents: Tensor,
            distance: float) -> bool:
        """Whether :meth:`get` would find these maps (in memory or on disk) instead of rendering them."""
        key = maps_key(self.backend, self.settings, model, texture, camera, poses, latents, distance, self.margin,
                       self.dtype)
        return self._find(category, key, camera)[0] is not None

    def get(self, category: str, model, texture: Tensor, camera: Camera, poses: Tensor, latents: Tensor,
            distance: float) -> SearchMaps:
        """Maps of ``model`` with the plain ``texture`` [b, q, q, C] for the feature-map ``camera``
        (its size, focal and principal point), poses [P, 3], latents [k, K] at ``distance``."""
        key = maps_key(self.backend, self.settings, model, texture, camera, poses, latents, distance, self.margin,
                       self.dtype)
        maps, folder = self._find(category, key, camera)
        if maps is None:
            r = self._renderer(camera.height + 2 * self.margin, camera.width + 2 * self.margin)
            r.reseed(maps_seed(key))  # the maps' samples follow from their key, not from what ran before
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

"""What inference runs with, loaded in one place: the trained model and the shape models
(:func:`load_models`) and the renderers (:class:`Renderers`, :func:`renderers_for`). The batch
runner (ntdm.inference.batch) and the worker processes (ntdm.inference.workers) both load
through here.
"""
from __future__ import annotations

import os
from contextlib import AbstractContextManager

import torch

from ntdm.determinism import deterministic
from ntdm.inference.config import InferenceConfig
from ntdm.inference.map_store import SearchMapStore
from ntdm.renderer import Renderer, backend_class, make_renderer


def load_models(model_dir: str | os.PathLike, shapes_dir: str | os.PathLike, device: str | torch.device = "cpu"):
    """(TrainedModel, {category: DeformableMesh}) from a training run and a shapes root, on
    ``device`` (inference then runs there: see ntdm.device)."""
    from ntdm.geometry import load_shape_models
    from ntdm.training.artifacts import load_trained

    trained = load_trained(model_dir, map_location=device)
    shapes = load_shape_models(shapes_dir, map_location=device)
    for m in shapes.values():
        m.to(device).eval()
        for p in m.parameters():
            p.requires_grad_(False)  # inference optimises z and s', never the shape network
    return trained, shapes


class Renderers:
    """Renderers of one backend, built once per image size (``make_renderer`` is not free), and
    the search-map stores of its settings."""

    def __init__(self, backend: str, **settings):
        self.backend = backend
        self.settings = settings
        self._cache: dict[tuple[int, int], Renderer] = {}
        self._stores: dict[tuple, SearchMapStore] = {}
        self._seed: int | None = None

    def get(self, height: int, width: int) -> Renderer:
        """The renderer of ``height x width`` pixels (built on first use, from the last seed)."""
        key = (int(height), int(width))
        if key not in self._cache:
            self._cache[key] = make_renderer(self.backend, *key, **self.settings)
            if self._seed is not None:
                self._cache[key].reseed(self._seed)
        return self._cache[key]

    def reseed(self, seed: int) -> None:
        """Restart the sample sequence of every renderer (a backend that samples: Mitsuba) from
        ``seed``, and start renderers built later from it too."""
        self._seed = int(seed)
        for r in self._cache.values():
            r.reseed(seed)

    def restart_samples(self) -> None:
        """Restart every renderer's sample sequence at its last seed (the one given to
        :meth:`reseed`, else its own first seed), so that what follows draws the same samples
        however many renders came before: the fits after a direct search, which renders every
        hypothesis, draw what they draw after a cached one, which renders none."""
        for r in self._cache.values():
            r.restart_samples()

    def render_threads(self, n: int | None) -> AbstractContextManager[None]:
        """Run with the backend's own render thread pool at ``n`` threads (``Renderer.render_threads``:
        Dr.Jit's for Mitsuba; None or a backend without one: as it is), restored after."""
        return backend_class(self.backend).render_threads(n)

    def search_store(self, cfg: InferenceConfig, directory: str | os.PathLike | None = None) -> SearchMapStore:
        """The SearchMapStore (ntdm.inference.map_store) of this backend and settings for
        ``cfg``'s map settings, kept across calls (and on disk under ``directory`` when given)."""
        key = (cfg.search_margin, cfg.search_dtype, cfg.init_batch, None if directory is None else str(directory))
        if key not in self._stores:
            self._stores[key] = SearchMapStore(self.backend, self.settings, directory, cfg.search_margin,
                                               cfg.search_dtype, cfg.init_batch)
        return self._stores[key]


@deterministic()
def renderers_for(trained, cfg: InferenceConfig, backend: str = "mitsuba") -> Renderers:
    """The renderers inference uses for ``trained``: ``cfg``'s renderer settings, with the
    model's view-bin temperature unless those set one."""
    settings = dict(cfg.renderer_settings)
    settings.setdefault("temperature", float(trained.temperature))
    return Renderers(backend, **settings)

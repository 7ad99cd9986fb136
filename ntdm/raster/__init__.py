"""The pure-PyTorch rasterization backend: ``make_renderer("raster", H, W, **settings)``.

rasterize.py (binning, hard z-buffer, barycentrics) -> soft.py (SoftRas-style soft silhouette)
-> renderer.py (``RasterRenderer``, ``RasterSettings``; ``F'`` by the texel gather of
ntdm.shading). The comparison with the Mitsuba backend (``ntdm compare-backends``) is an
experiment: ntdm.experiments.compare_backends.
"""
from ntdm.raster.renderer import RasterRenderer, RasterSettings

__all__ = ["RasterRenderer", "RasterSettings"]

"""The pure-PyTorch rasterization backend: ``make_renderer("raster", H, W, **settings)``.

rasterize.py (binning, hard z-buffer, barycentrics) -> soft.py (SoftRas-style soft silhouette)
-> texels.py (F' by texel gathering) -> renderer.py (``RasterRenderer``, ``RasterSettings``);
compare.py runs the comparison with the Mitsuba backend (``ntdm compare-backends``).
"""
from ntdm.raster.renderer import RasterRenderer, RasterSettings

__all__ = ["RasterRenderer", "RasterSettings"]

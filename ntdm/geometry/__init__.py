"""Deformable meshes learned from CAD models: ``Gamma(z) = s * (v + Psi(v, z))``.

- :mod:`ntdm.geometry.deformable`: the model (``DeformableMesh``), ``load_shape_models``
- :mod:`ntdm.geometry.distance`: exact batched point-triangle distances
- :mod:`ntdm.geometry.fitting`: fitting to a category's CAD meshes (``fit_shapes``)
- :mod:`ntdm.geometry.quality`: flipped/collapsed faces, Chamfer distance
- :mod:`ntdm.geometry.regularizers`: normal consistency, Laplacian smoothing
"""
from ntdm.geometry.deformable import DeformableMesh, interpolate_latents, load_shape_models
from ntdm.geometry.fitting import ShapeFitConfig, fit_shape_model, fit_shapes

__all__ = ["DeformableMesh", "ShapeFitConfig", "fit_shape_model", "fit_shapes", "interpolate_latents",
           "load_shape_models"]

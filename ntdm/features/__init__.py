"""Image feature extractors (stride-8 unit features); see :mod:`ntdm.features.backbone`."""
from ntdm.features.backbone import BACKBONES, DEFAULT_BACKBONE, STRIDE, ResNetExt, make_backbone, upsample_features

__all__ = ["BACKBONES", "DEFAULT_BACKBONE", "STRIDE", "ResNetExt", "make_backbone", "upsample_features"]

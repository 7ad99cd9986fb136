"""Data: NeMo-layout loaders (PASCAL3D+, Occluded PASCAL3D+, OOD-CV) and the offline benchmark generator.

``from ntdm.data import Pascal3DDataset, collate, load_cad_models``; the generator is
``ntdm.data.generate.generate`` (command ``ntdm make-data``). Importing this package does not
load Mitsuba; the synthesis modules do.
"""
from ntdm.data.annotations import Annotation, AnnotationError, read_annotation, write_annotation
from ntdm.data.cad import CATEGORIES, build_cad_model, load_cad_models
from ntdm.data.dataset import LEVELS, Pascal3DDataset, collate, read_image

__all__ = [
    "CATEGORIES", "LEVELS", "Annotation", "AnnotationError", "Pascal3DDataset", "build_cad_model",
    "collate", "load_cad_models", "read_annotation", "read_image", "write_annotation",
]

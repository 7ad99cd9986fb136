"""Training settings: :class:`TrainConfig` (the paper's defaults where it gives them) and the
:data:`FAST` CPU demo preset (``TrainConfig().replace(**FAST)``)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ntdm.features.backbone import BACKBONES, DEFAULT_BACKBONE, STRIDE
from ntdm.image_to_surface import MAX_EXTENT
from ntdm.settings import (
    BOOL,
    INT,
    NON_NEGATIVE_INT,
    NON_NEGATIVE_NUMBER,
    ONE_OF,
    POSITIVE_INT,
    POSITIVE_NUMBER,
    PROBABILITY,
    Check,
    Settings,
    setting,
)
from ntdm.shading import N_BINS, TEMPERATURE

BAND = Check(lambda v: len(v) == 2 and 0.0 <= v[0] < v[1] <= 1.0, "(lo, hi) with 0 <= lo < hi <= 1")
WEIGHTS = Check(lambda v: isinstance(v, bool) or (isinstance(v, str) and bool(v)),
                "True (the shipped ImageNet weights), False, or a weights file path")
FRACTION = Check(lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and 0.0 <= v <= 1.0,
                 "a fraction in [0, 1]")
NAME = Check(lambda v: isinstance(v, str) and bool(v), "a non-empty str")


@dataclass
class TrainConfig(Settings):
    """Training settings; the defaults are the paper's where it gives them (every field checked
    on construction: ntdm.settings)."""

    backbone: str = setting(DEFAULT_BACKBONE, ONE_OF(tuple(BACKBONES)))
    pretrained: bool | str = setting(True, WEIGHTS)  # True: shipped ImageNet weights; a path: a torchvision checkpoint
    feature_dim: int = setting(128, POSITIVE_INT)
    n_bins: int = setting(N_BINS, POSITIVE_INT)
    texture_size: int = setting(256, POSITIVE_INT)
    view_temperature: float = setting(TEMPERATURE, POSITIVE_NUMBER)
    epochs: int = setting(800, NON_NEGATIVE_INT)
    batch_size: int = setting(8, POSITIVE_INT)
    lr: float = setting(1e-4, POSITIVE_NUMBER)
    lr_decay: float = setting(0.998, POSITIVE_NUMBER)  # exponential decay factor per epoch
    momentum: float = setting(0.9, PROBABILITY)  # texture momentum
    temperature: float = setting(0.07, POSITIVE_NUMBER)  # contrastive softmax temperature (NeMo)
    tau: float = setting(0.2, POSITIVE_NUMBER)  # negatives / accuracy radius, chord length on the unit template sphere
    n_positive: int = setting(1000, POSITIVE_INT)
    n_negative: int = setting(2000, NON_NEGATIVE_INT)
    n_class_negative: int = setting(500, NON_NEGATIVE_INT)  # texels of the other categories (split evenly)
    background_size: int = setting(2048, POSITIVE_INT)
    background_per_image: int = setting(32, NON_NEGATIVE_INT)
    # Background features come only from pixels at least this many image pixels from the object:
    # the backbone's receptive field carries the object into the pixels around it, and a bank of
    # such features outscores the texture on the object itself (cf. NeMo's mask_remove_near).
    background_margin: int = setting(16, NON_NEGATIVE_INT)
    max_extent: float = setting(MAX_EXTENT, POSITIVE_NUMBER)
    # The uv fragment resolution; < 8 upsamples the features bilinearly first
    fragment_stride: int = setting(STRIDE, ONE_OF((1, 2, 4, 8)))
    # Occlusion augmentation (ntdm.training.occlusion): the probability that a training image is
    # covered by occluders at a step, and the band of its silhouette's covered fraction. 0: the
    # paper's unoccluded training.
    occlusion: float = setting(0.0, PROBABILITY)
    occlusion_band: tuple[float, float] = setting((0.2, 0.7), BAND)
    # Photometric randomisation (ntdm.training.photometric): the probability that a training image
    # passes through a random camera (white balance, exposure, contrast, saturation, gamma, blur,
    # noise, JPEG) at a step. 0: the paper's images as they are.
    photometric: float = setting(0.0, PROBABILITY)
    # Flip negatives (ntdm.training.loss; not in the paper): the weight, in the softmax, of one hard
    # negative per positive, the texel its pixel would see under the azimuth flip of the pose
    # (a + pi), where the flip hits and that texel lies farther than tau. 0: none.
    flip_negatives: float = setting(0.0, NON_NEGATIVE_NUMBER)
    # The run stops (ntdm.training.faults.TrainingFaultError) when more than this many faults per
    # sample (an image at a step trained other than configured: occluders that could not be
    # placed, no visible texel) have occurred, checked after every epoch. Not a result setting:
    # a run resumes under another bound.
    max_fault_fraction: float = setting(0.1, FRACTION)
    renderer: str = setting("mitsuba", NAME)  # G-buffer backend ("raster": the rasterizer)
    freeze_bn: bool = setting(True, BOOL)
    checkpoint_every: int = setting(50, NON_NEGATIVE_INT)  # steps; a checkpoint is also written after every epoch
    seed: int = setting(0, INT)

    def __post_init__(self) -> None:
        self.occlusion_band = tuple(float(x) for x in self.occlusion_band)  # a list after a JSON round trip
        super().__post_init__()

    def replace(self, **changes) -> "TrainConfig":
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ValueError(f"TrainConfig: unknown setting(s) {sorted(unknown)}")
        return dataclasses.replace(self, **changes)


# The CPU demo setting, minutes of training on 2 cores. fragment_stride 4: on small crops (16x20
# feature maps) thin objects such as aeroplanes have almost no 2x2 on-object blocks at stride 8;
# a stride-4 fragment of the bilinearly upsampled features covers every training image
# (docs/decisions/018-fragment-stride-4.md).
FAST = dict(texture_size=64, epochs=6, batch_size=4, lr=3e-4, lr_decay=0.9, n_positive=300,
            n_negative=600, n_class_negative=150, background_size=512, background_per_image=16,
            fragment_stride=4)

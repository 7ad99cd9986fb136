"""Training settings: :class:`TrainConfig` (the paper's defaults where it gives them) and the
:data:`FAST` CPU demo preset (``TrainConfig().replace(**FAST)``)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ntdm.features.backbone import DEFAULT_BACKBONE, STRIDE
from ntdm.image_to_surface import MAX_EXTENT
from ntdm.shading import N_BINS, TEMPERATURE


@dataclass
class TrainConfig:
    """Training settings; the defaults are the paper's where it gives them."""

    backbone: str = DEFAULT_BACKBONE
    pretrained: bool | str = True  # True: shipped ImageNet weights; a path: a torchvision checkpoint
    feature_dim: int = 128
    n_bins: int = N_BINS
    texture_size: int = 256
    view_temperature: float = TEMPERATURE
    epochs: int = 800
    batch_size: int = 8
    lr: float = 1e-4
    lr_decay: float = 0.998  # exponential decay factor per epoch
    momentum: float = 0.9  # texture momentum
    temperature: float = 0.07  # contrastive softmax temperature (NeMo)
    tau: float = 0.2  # negatives / accuracy radius, chord length on the unit template sphere
    n_positive: int = 1000
    n_negative: int = 2000
    n_class_negative: int = 500  # texels of the other categories (split evenly)
    background_size: int = 2048
    background_per_image: int = 32
    # Background features come only from pixels at least this many image pixels from the object:
    # the backbone's receptive field carries the object into the pixels around it, and a bank of
    # such features outscores the texture on the object itself (cf. NeMo's mask_remove_near).
    background_margin: int = 16
    max_extent: float = MAX_EXTENT
    fragment_stride: int = STRIDE  # uv fragment resolution; < 8 upsamples the features bilinearly first
    # Occlusion augmentation (ntdm.training.occlusion): the probability that a training image is
    # covered by occluders at a step, and the band of its silhouette's covered fraction. 0: the
    # paper's unoccluded training.
    occlusion: float = 0.0
    occlusion_band: tuple[float, float] = (0.2, 0.7)
    # Photometric randomisation (ntdm.training.photometric): the probability that a training image
    # passes through a random camera (white balance, exposure, contrast, saturation, gamma, blur,
    # noise, JPEG) at a step. 0: the paper's images as they are.
    photometric: float = 0.0
    # Flip negatives (ntdm.training.loss; not in the paper): the weight, in the softmax, of one hard
    # negative per positive, the texel its pixel would see under the azimuth flip of the pose
    # (a + pi), where the flip hits and that texel lies farther than tau. 0: none.
    flip_negatives: float = 0.0
    # The run stops (ntdm.training.faults.TrainingFaultError) when more than this many faults per
    # sample (an image at a step trained other than configured: occluders that could not be
    # placed, no visible texel) have occurred, checked after every epoch. Not a result setting:
    # a run resumes under another bound.
    max_fault_fraction: float = 0.1
    renderer: str = "mitsuba"  # G-buffer backend ("raster": the rasterizer)
    freeze_bn: bool = True
    checkpoint_every: int = 50  # steps; a checkpoint is also written after every epoch
    seed: int = 0

    def __post_init__(self) -> None:
        self.occlusion_band = tuple(float(x) for x in self.occlusion_band)  # a list after a JSON round trip
        if not 0.0 <= self.occlusion <= 1.0:
            raise ValueError(f"occlusion: expected a probability in [0, 1], got {self.occlusion}")
        if not 0.0 <= self.photometric <= 1.0:
            raise ValueError(f"photometric: expected a probability in [0, 1], got {self.photometric}")
        lo, hi = self.occlusion_band if len(self.occlusion_band) == 2 else (-1.0, -1.0)
        if not 0.0 <= lo < hi <= 1.0:
            raise ValueError(f"occlusion_band: expected (lo, hi) with 0 <= lo < hi <= 1, got {self.occlusion_band}")
        if not 0.0 <= self.max_fault_fraction <= 1.0:
            raise ValueError(f"max_fault_fraction: expected a fraction in [0, 1], got {self.max_fault_fraction}")
        if not (self.flip_negatives >= 0.0 and self.flip_negatives < float("inf")):
            raise ValueError(f"flip_negatives: expected a finite weight >= 0, got {self.flip_negatives}")
        if self.fragment_stride not in (1, 2, 4, 8):
            raise ValueError(f"fragment_stride: expected 1, 2, 4 or 8 (a divisor of the backbone stride), "
                             f"got {self.fragment_stride}")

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

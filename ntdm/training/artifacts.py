"""The trained model a run leaves behind: ``run_dir/model.pt`` (the contract inference codes against).

``model.pt`` is a torch file with a ``format_version`` and the fields

=============== ================================================================================
field           content
=============== ================================================================================
backbone        ``{"name", "feature_dim", "state_dict"}`` rebuilt by ntdm.features.make_backbone
textures        ``{category: Tensor[b, q, q, d]}`` unit neural textures (view bins first)
background      ``Tensor[K, d]`` the unit background bank (FIFO of off-object features)
categories      list of category names (the textures' keys, in training order)
temperature     the view-bin softmax temperature T of ntdm.shading.view_coefficients
stride          8, the backbone's output stride (use Camera.scaled(1 / stride))
config          the training configuration (a dict), for the record
=============== ================================================================================

The background's use at inference: a pixel's beta is its best-matching bank entry (``max_j
f . beta_j``), or the bank mean for a single vector; the bank itself is what training contrasted
against.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import Tensor, nn

from ntdm.features.backbone import make_backbone
from ntdm.io import atomic_write, load_state, load_torch_file

FORMAT_VERSION = 1
MODEL_FILE = "model.pt"
_FIELDS = ("backbone", "textures", "background", "categories", "temperature", "stride", "config")


@dataclass
class TrainedModel:
    backbone: nn.Module  # image [N, 3, H, W] in [0, 1] -> unit features [N, d, H/8, W/8], eval mode
    textures: dict[str, Tensor]  # category -> [b, q, q, d]
    background: Tensor  # [K, d] unit background bank
    categories: list[str]
    temperature: float  # view-bin softmax temperature T
    stride: int = 8
    config: dict = field(default_factory=dict)


def save_trained(run_dir: str | os.PathLike, backbone: nn.Module, textures: dict[str, Tensor], background: Tensor,
                 temperature: float, stride: int = 8, config: dict | None = None) -> Path:
    """Write ``run_dir/model.pt`` atomically; ``backbone`` is a ResNetExt of ntdm.features."""
    name = getattr(backbone, "name", None)
    if name is None:
        raise ValueError("backbone: expected an ntdm.features backbone (with .name and .feature_dim)")
    payload = {
        "format_version": FORMAT_VERSION,
        "backbone": {"name": name, "feature_dim": int(backbone.feature_dim),
                     "state_dict": {k: v.detach().cpu() for k, v in backbone.state_dict().items()}},
        "textures": {c: t.detach().cpu().contiguous() for c, t in textures.items()},
        "background": background.detach().cpu().contiguous(),
        "categories": list(textures),
        "temperature": float(temperature),
        "stride": int(stride),
        "config": dict(config or {}),
    }
    return atomic_write(Path(run_dir) / MODEL_FILE, lambda tmp: torch.save(payload, tmp))


def load_trained(run_dir: str | os.PathLike, map_location: str | torch.device = "cpu") -> TrainedModel:
    """Read ``run_dir/model.pt``; raises FileNotFoundError / ValueError naming the file and the field."""
    path = Path(run_dir) / MODEL_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no trained model here (run `ntdm train --out {run_dir}`)")
    fix = f"delete it and retrain (`ntdm train --out {run_dir}`)"
    payload = load_torch_file(path, "trained model (model.pt of `ntdm train`)", fix, map_location)
    if not isinstance(payload, dict) or payload.get("format_version") != FORMAT_VERSION:
        got = payload.get("format_version") if isinstance(payload, dict) else type(payload).__name__
        raise ValueError(f"{path}: format_version {got!r}, this ntdm reads {FORMAT_VERSION}")
    missing = [k for k in _FIELDS if k not in payload]
    if missing:
        raise ValueError(f"{path}: missing field(s) {missing}")
    bb = payload["backbone"]
    for key in ("name", "feature_dim", "state_dict"):
        if key not in bb:
            raise ValueError(f"{path}: field 'backbone' lacks '{key}'")
    try:
        backbone = make_backbone(bb["name"], bb["feature_dim"], pretrained=False)
    except (ValueError, KeyError, TypeError) as err:
        raise ValueError(f"{path}: field 'backbone': cannot build {bb['name']!r} with feature_dim "
                         f"{bb['feature_dim']!r} ({err}); {fix}") from None
    load_state(backbone, bb["state_dict"], path, "backbone.state_dict", fix)
    backbone.to(map_location).eval()
    textures = payload["textures"]
    if list(textures) != list(payload["categories"]):
        raise ValueError(f"{path}: field 'textures' has categories {list(textures)}, "
                         f"field 'categories' says {payload['categories']}")
    d = int(bb["feature_dim"])
    for c, t in textures.items():
        if t.dim() != 4 or t.shape[1] != t.shape[2] or t.shape[-1] != d:
            raise ValueError(f"{path}: texture '{c}' has shape {tuple(t.shape)}, expected [b, q, q, {d}]")
        if not bool(torch.isfinite(t).all()):
            raise ValueError(f"{path}: texture '{c}': expected finite values, got "
                             f"{int((~torch.isfinite(t)).sum())} NaN or inf value(s); {fix}")
        if t.shape[0] < 1 or t.shape[1] < 1:
            raise ValueError(f"{path}: texture '{c}' has shape {tuple(t.shape)}, expected b >= 1 bins, q >= 1")
    if payload["background"].dim() != 2 or payload["background"].shape[1] != d:
        raise ValueError(f"{path}: field 'background' has shape {tuple(payload['background'].shape)}, expected [K, {d}]")
    if not bool(torch.isfinite(payload["background"]).all()):
        raise ValueError(f"{path}: field 'background': expected finite values, got NaN or inf; {fix}")
    temperature, stride = payload["temperature"], payload["stride"]
    if isinstance(temperature, bool) or not isinstance(temperature, (int, float)) or not math.isfinite(temperature) \
            or temperature <= 0:
        raise ValueError(f"{path}: field 'temperature': expected a finite number > 0, got {temperature!r}; {fix}")
    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
        raise ValueError(f"{path}: field 'stride': expected a positive int, got {stride!r}; {fix}")
    return TrainedModel(backbone, dict(textures), payload["background"], list(payload["categories"]),
                        float(payload["temperature"]), int(payload["stride"]), dict(payload["config"]))

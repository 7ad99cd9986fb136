"""The deformable mesh of a category: ``Gamma(z) = { s * s' * (v + Psi(v, z)) : v in template }``.

``Psi`` is a coordinate MLP in the manner of NeRS' deformation field (Zhang et al. 2021): the
template position ``v`` (unit sphere, object frame, z up) goes through a positional encoding
``[v, sin(2^l pi v), cos(2^l pi v)]_{l < L}``, is concatenated with the shape latent ``z`` and
mapped to a displacement [3]. The latent is one-hot over the category's CAD models by default
(``z_k = e_k`` for CAD model k), so the average shape is ``z = 1/n`` and shapes in between are
convex combinations. ``s = [s_x, s_y, s_z]`` is the learned average per-axis scale (stored as its
log so it stays positive), ``s'`` an optional instance scale (inference optimises it; default 1).
The last layer of ``Psi`` starts at zero, so an untrained model is the scaled template.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ntdm.io import atomic_write, load_state, load_torch_file, write_json
from ntdm.template import DEFAULT_LEVEL, icosphere

FORMAT_VERSION = 2  # 2: the leaky softplus of DeformationField (1: softplus, whose units could die)
MODEL_FILE = "model.pt"
CONFIG_FILE = "config.json"


def positional_encoding(x: Tensor, n_freqs: int) -> Tensor:
    """NeRF/NeRS encoding of points [..., D] -> [..., D * (1 + 2 * n_freqs)]."""
    freqs = (2.0 ** torch.arange(n_freqs, dtype=x.dtype, device=x.device)) * math.pi
    angles = (x[..., None, :] * freqs[:, None]).flatten(-2)  # [..., n_freqs * D]
    return torch.cat([x, torch.sin(angles), torch.cos(angles)], dim=-1)


class LeakySoftplus(nn.Module):
    """``softplus(beta x) / beta + leak x``: smooth (no kinks in the surface) and never flat.

    A plain softplus with beta = 10 is flat for inputs below about -0.5: fitting many CAD models
    at once, Adam pushed every unit of the last hidden layer there within 20 steps, after which no
    latent changed the shape (every subtype fitted as one ellipsoid). The leak keeps a gradient.
    """

    def __init__(self, beta: float = 10.0, leak: float = 0.01):
        super().__init__()
        self.beta, self.leak = beta, leak

    def forward(self, x: Tensor) -> Tensor:
        return F.softplus(x, beta=self.beta) + self.leak * x


class DeformationField(nn.Module):
    """``Psi(v, z)``: template points [..., 3] and latents [..., K] -> displacements [..., 3]."""

    def __init__(self, latent_dim: int, n_freqs: int = 4, hidden: int = 128, layers: int = 3):
        super().__init__()
        if latent_dim < 1 or n_freqs < 0 or hidden < 1 or layers < 1:
            raise ValueError(f"DeformationField: latent_dim, hidden, layers must be >= 1 and n_freqs >= 0; "
                             f"got {latent_dim}, {hidden}, {layers}, {n_freqs}")
        self.n_freqs = n_freqs
        dims = [3 * (1 + 2 * n_freqs) + latent_dim] + [hidden] * layers
        blocks: list[nn.Module] = []
        for d_in, d_out in zip(dims[:-1], dims[1:]):
            blocks += [nn.Linear(d_in, d_out), LeakySoftplus()]
        self.body = nn.Sequential(*blocks)
        self.head = nn.Linear(hidden, 3)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def forward(self, v: Tensor, z: Tensor) -> Tensor:
        z = z.expand(*v.shape[:-1], z.shape[-1])
        return self.head(self.body(torch.cat([positional_encoding(v, self.n_freqs), z], dim=-1)))


class DeformableMesh(nn.Module):
    """A category's deformable mesh (see the module doc).

    Buffers: ``template`` [V, 3] unit icosphere, ``faces`` [F, 3] int64 (outward winding).
    Attributes: ``latent_dim`` (K), ``category``, ``cad_names`` (the CAD model of each one-hot
    latent, in order), ``subtypes`` (the CAD subtypes: [(name, [1-based latent indices of its
    instances])], default every CAD model its own subtype), ``config`` (what :meth:`load` needs to
    rebuild the module).
    """

    def __init__(self, latent_dim: int, category: str = "", cad_names: list[str] | None = None,
                 level: int = DEFAULT_LEVEL, n_freqs: int = 4, hidden: int = 128, layers: int = 3,
                 init_scale: tuple[float, float, float] = (1.0, 1.0, 1.0),
                 subtypes: list[tuple[str, list[int]]] | None = None):
        super().__init__()
        cad_names = list(cad_names) if cad_names is not None else [f"{i + 1:02d}" for i in range(latent_dim)]
        if len(cad_names) != latent_dim:
            raise ValueError(f"cad_names: expected {latent_dim} names (one per latent), got {len(cad_names)}")
        subtypes = [(str(n), [int(i) for i in idx]) for n, idx in subtypes] if subtypes is not None \
            else [(name, [k + 1]) for k, name in enumerate(cad_names)]
        covered = sorted(i for _, idx in subtypes for i in idx)
        if covered != list(range(1, latent_dim + 1)):
            raise ValueError(f"subtypes: expected every latent index 1..{latent_dim} in exactly one subtype, "
                             f"got {[(n, idx) for n, idx in subtypes]}")
        if len(init_scale) != 3 or min(init_scale) <= 0:
            raise ValueError(f"init_scale: expected 3 positive values, got {init_scale}")
        template, faces = icosphere(level)
        self.register_buffer("template", template)
        self.register_buffer("faces", faces)
        self.latent_dim = latent_dim
        self.category = category
        self.cad_names = cad_names
        self.subtypes = subtypes
        self.config = {"latent_dim": latent_dim, "category": category, "cad_names": cad_names,
                       "level": level, "n_freqs": n_freqs, "hidden": hidden, "layers": layers,
                       "subtypes": [{"name": n, "latents": idx} for n, idx in subtypes]}
        self.psi = DeformationField(latent_dim, n_freqs, hidden, layers)
        self.log_scale = nn.Parameter(torch.log(torch.tensor(init_scale, dtype=torch.float32)))

    @property
    def scale(self) -> Tensor:
        """The average per-axis scale s [3] (object x, y, z)."""
        return self.log_scale.exp()

    def forward(self, z: Tensor, instance_scale: Tensor | None = None) -> Tensor:
        """Vertices of Gamma(z): z [K] or [B, K], instance_scale [3] / [B, 3] / None -> [V, 3] / [B, V, 3]."""
        if z.ndim not in (1, 2) or z.shape[-1] != self.latent_dim:
            raise ValueError(f"z: expected shape [{self.latent_dim}] or [B, {self.latent_dim}], got {tuple(z.shape)}")
        batched = z.ndim == 2 or (instance_scale is not None and instance_scale.ndim == 2)
        zb = z.reshape(-1, 1, self.latent_dim)  # [B or 1, 1, K]
        v = self.template
        verts = (v + self.psi(v.expand(zb.shape[0], -1, -1), zb)) * self.scale
        if instance_scale is not None:
            if instance_scale.ndim not in (1, 2) or instance_scale.shape[-1] != 3:
                raise ValueError(f"instance_scale: expected shape [3] or [B, 3], got {tuple(instance_scale.shape)}")
            if z.ndim == 2 and instance_scale.ndim == 2 and instance_scale.shape[0] != z.shape[0]:
                raise ValueError(f"instance_scale: batch {instance_scale.shape[0]} != z batch {z.shape[0]}")
            verts = verts * instance_scale.reshape(-1, 1, 3)
        return verts if batched else verts[0]

    def one_hot(self, cad_index: int) -> Tensor:
        """The latent of CAD model ``cad_index`` (1-based, as PASCAL3D+'s cad_index) -> [K]."""
        if not 1 <= int(cad_index) <= self.latent_dim:
            raise ValueError(f"cad_index: expected 1..{self.latent_dim} for category "
                             f"'{self.category}', got {cad_index}")
        z = torch.zeros(self.latent_dim, device=self.template.device)
        z[int(cad_index) - 1] = 1.0
        return z

    def subtype_latents(self) -> Tensor:
        """One latent per CAD subtype [S, K]: the mean of its instances' one-hot latents (the
        paper's one start per ground-truth subtype; with one CAD model per subtype, its one-hot)."""
        z = torch.zeros(len(self.subtypes), self.latent_dim, device=self.template.device)
        for s, (_, idx) in enumerate(self.subtypes):
            z[s, [i - 1 for i in idx]] = 1.0 / len(idx)
        return z

    def average_latent(self) -> Tensor:
        """The average shape's latent ``z = 1/n`` [K]."""
        return torch.full((self.latent_dim,), 1.0 / self.latent_dim, device=self.template.device)

    def save(self, directory: str | os.PathLike) -> None:
        """Write ``directory/model.pt`` (state dict) and ``directory/config.json``, atomically."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        config = {"format_version": FORMAT_VERSION, **self.config,
                  "scale": [float(x) for x in self.scale.detach()]}
        payload = {"format_version": FORMAT_VERSION, "config": config, "state_dict": self.state_dict()}
        atomic_write(directory / MODEL_FILE, lambda tmp: torch.save(payload, tmp))
        write_json(directory / CONFIG_FILE, config)

    @classmethod
    def load(cls, directory: str | os.PathLike, map_location: str | torch.device = "cpu") -> "DeformableMesh":
        """Rebuild a model written by :meth:`save`, on ``map_location``; raises ValueError on a wrong format."""
        path = Path(directory) / MODEL_FILE
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no deformable mesh model here (expected model.pt + config.json)")
        fix = f"delete {directory} and refit it (`ntdm fit-shapes`)"
        payload = load_torch_file(path, "deformable mesh model (model.pt of `ntdm fit-shapes`)", fix, map_location)
        version = payload.get("format_version") if isinstance(payload, dict) else None
        if version != FORMAT_VERSION:
            raise ValueError(f"{path}: format_version {version!r}, this ntdm reads {FORMAT_VERSION}")
        for key in ("config", "state_dict"):
            if key not in payload:
                raise ValueError(f"{path}: missing field '{key}'")
        cfg = payload["config"]
        try:
            subtypes = [(g["name"], g["latents"]) for g in cfg["subtypes"]] if "subtypes" in cfg else None
            model = cls(cfg["latent_dim"], cfg["category"], cfg["cad_names"], cfg["level"],
                        cfg["n_freqs"], cfg["hidden"], cfg["layers"], subtypes=subtypes)
        except (KeyError, TypeError) as err:
            raise ValueError(f"{path}: config lacks field {err}") from None
        load_state(model, payload["state_dict"], path, "state_dict", fix)
        model.to(map_location)  # load_state copies into the CPU model: move it where the caller asked
        bad = [k for k, v in payload["state_dict"].items()
               if isinstance(v, Tensor) and v.is_floating_point() and not bool(torch.isfinite(v).all())]
        if bad:
            raise ValueError(f"{path}: field 'state_dict': expected finite values, got NaN or inf in {bad}; {fix}")
        return model


def interpolate_latents(z_a: Tensor, z_b: Tensor, steps: int) -> Tensor:
    """Latents on the segment from z_a to z_b [K]: -> [steps, K] (both ends included)."""
    if z_a.shape != z_b.shape or z_a.ndim != 1:
        raise ValueError(f"z_a, z_b: expected two [K] latents, got {tuple(z_a.shape)} and {tuple(z_b.shape)}")
    if steps < 2:
        raise ValueError(f"steps: expected >= 2, got {steps}")
    t = torch.linspace(0.0, 1.0, steps, dtype=z_a.dtype, device=z_a.device)[:, None]
    return (1 - t) * z_a + t * z_b


def load_shape_models(root: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, DeformableMesh]:
    """Every model under ``root/{category}/model.pt`` -> {category: DeformableMesh} (sorted), on ``map_location``."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: shape model folder does not exist")
    models = {d.name: DeformableMesh.load(d, map_location)
              for d in sorted(root.iterdir()) if (d / MODEL_FILE).is_file()}
    if not models:
        raise FileNotFoundError(f"{root}: no {{category}}/{MODEL_FILE} inside (run `ntdm fit-shapes`)")
    return models

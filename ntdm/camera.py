"""Pinhole camera and pose in the PASCAL3D+ / NeMo convention.

Object frame: z up, the front faces -y. A pose is (azimuth a, elevation e, in-plane theta,
distance d), radians and object units. The camera centre is
``C = (d cos e sin a, -d cos e cos a, d sin e)`` and the rotation
``R = Rz(theta) @ Rx(-(pi/2 - e)) @ Rz(-a)`` maps object directions to camera space, in which the
camera looks down -z with +x to the right and +y up (PASCAL3D+ ``project_points_3d_to_2d``:
``[x, y, w] = diag(f, f, -1) @ P``). A camera-space point ``P = R (X - C)`` lands on the
continuous image coordinates ``col = px + f * P_x / (-P_z)``, ``row = py - f * P_y / (-P_z)``;
pixel ``(row i, col j)`` covers ``[i, i+1) x [j, j+1)``, so its centre is ``(i + 0.5, j + 0.5)``.

``focal`` is ``viewport * f`` in pixels (3000 at full resolution); feature maps use the camera
scaled by the backbone's stride (:meth:`Camera.scaled`). Everything here is differentiable torch,
so gradients of a rendering reach the angles and the distance.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import Tensor

from ntdm.device import available_device
from ntdm.io import to_list, to_numpy

FOCAL = 3000.0  # viewport (3000) * focal (1) of PASCAL3D+, in pixels
DISTANCE = 5.0  # NeMo crops normalise every object to this distance
TENSOR_FIELDS = ("azimuth", "elevation", "theta", "distance", "principal")


def _as_tensor(x, like: Tensor | None = None) -> Tensor:
    if isinstance(x, Tensor):
        return x
    dtype = like.dtype if like is not None else torch.float32
    device = like.device if like is not None else None
    return torch.as_tensor(x, dtype=dtype, device=device)


def _as_tensors(first, *rest) -> list[Tensor]:
    """Tensors of the first argument's dtype/device (scalars allowed), e.g. a batched azimuth
    with scalar elevation and distance."""
    a = _as_tensor(first)
    return [a] + [_as_tensor(x, a) for x in rest]


def rot_x(a: Tensor) -> Tensor:
    """Right-handed rotation about x by ``a`` radians. ``a``: [...] -> [..., 3, 3]."""
    c, s = torch.cos(a), torch.sin(a)
    o, z = torch.ones_like(a), torch.zeros_like(a)
    return torch.stack([o, z, z, z, c, -s, z, s, c], -1).reshape(*a.shape, 3, 3)


def rot_z(a: Tensor) -> Tensor:
    """Right-handed rotation about z by ``a`` radians. ``a``: [...] -> [..., 3, 3]."""
    c, s = torch.cos(a), torch.sin(a)
    o, z = torch.ones_like(a), torch.zeros_like(a)
    return torch.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(*a.shape, 3, 3)


def view_rotation(azimuth, elevation) -> Tensor:
    """``R_rot = Rx(-(pi/2 - e)) @ Rz(-a)`` (no in-plane rotation). [...] -> [..., 3, 3]."""
    a = _as_tensor(azimuth)
    e = _as_tensor(elevation, a)
    return rot_x(e - math.pi / 2) @ rot_z(-a)


def pose_rotation(azimuth, elevation, theta) -> Tensor:
    """Full rotation ``R = Rz(theta) @ R_rot``, the one pose errors are measured on. [..., 3, 3]."""
    a = _as_tensor(azimuth)
    return rot_z(_as_tensor(theta, a)) @ view_rotation(a, elevation)


def camera_center(azimuth, elevation, distance) -> Tensor:
    """Camera centre in the object frame. [...] -> [..., 3]."""
    a, e, d = torch.broadcast_tensors(*_as_tensors(azimuth, elevation, distance))
    return torch.stack(
        [d * torch.cos(e) * torch.sin(a), -d * torch.cos(e) * torch.cos(a), d * torch.sin(e)], -1
    )


def angles_from_rotation(R: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Invert :func:`pose_rotation`: ``R [..., 3, 3]`` -> (azimuth, elevation, theta).

    Azimuth in (-pi, pi], elevation in [-pi/2, pi/2], theta in (-pi, pi]. At elevation +-pi/2
    azimuth and theta are not separable (the camera looks straight down/up).
    """
    elevation = torch.asin(R[..., 2, 2].clamp(-1.0, 1.0))
    azimuth = torch.atan2(R[..., 2, 0], -R[..., 2, 1])
    theta = torch.atan2(-R[..., 0, 2], R[..., 1, 2])
    return azimuth, elevation, theta


def rotation_error(R_pred, R_gt) -> Tensor:
    """Geodesic distance ``||logm(R_pred^T R_gt)||_F / sqrt(2)`` in radians, in [0, pi].

    Equals the angle of the relative rotation, ``acos((tr(R_pred^T R_gt) - 1) / 2)``. Shapes
    [..., 3, 3]; NaN inputs give NaN (callers count a NaN prediction as error pi).
    """
    R_pred = _as_tensor(R_pred).double()
    R_gt = _as_tensor(R_gt).to(R_pred)
    trace = torch.einsum("...ij,...ij->...", R_pred, R_gt)  # tr(R_pred^T R_gt)
    return torch.acos(((trace - 1.0) / 2.0).clamp(-1.0, 1.0))


@dataclass(frozen=True)
class Camera:
    """A PASCAL3D+ pinhole camera for an image of ``height x width`` pixels.

    Fields are tensors of shape [] (one camera) or [B] (a batch of B pose hypotheses);
    ``principal`` is [2] or [B, 2] as (px = column, py = row) in pixels.
    """

    azimuth: Tensor
    elevation: Tensor
    theta: Tensor
    distance: Tensor
    principal: Tensor
    height: int
    width: int
    focal: float = FOCAL

    def __post_init__(self) -> None:
        """Refuse a camera that cannot render: every message names the field, what was expected
        and what came (a handful of ``isfinite`` reductions, no copies: cheap on hot paths)."""
        for name in TENSOR_FIELDS:
            value = getattr(self, name)
            if not isinstance(value, Tensor):
                raise ValueError(f"camera.{name}: expected a torch.Tensor, got {type(value).__name__}")
            if not value.is_floating_point():
                raise ValueError(f"camera.{name}: expected a floating-point tensor, got {value.dtype}")
            if not value.is_meta and not bool(torch.isfinite(value.detach()).all()):
                raise ValueError(f"camera.{name}: expected finite values, got {to_list(value)}")
        # Meta tensors (shapes without values, e.g. a device move checked without a device) have
        # no values to check.
        if not self.distance.is_meta and bool((self.distance.detach() <= 0).any()):
            raise ValueError(f"camera.distance: expected positive values, got {to_list(self.distance)}")
        if self.principal.dim() < 1 or self.principal.shape[-1] != 2:
            raise ValueError(f"camera.principal: expected shape [2] or [B, 2] (px, py), got {tuple(self.principal.shape)}")
        focal = self.focal
        if isinstance(focal, bool) or not isinstance(focal, numbers.Real) or not math.isfinite(focal) or focal <= 0:
            raise ValueError(f"camera.focal: expected a positive finite number of pixels, got {focal!r}")
        for name in ("height", "width"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
                raise ValueError(f"camera.{name}: expected a positive int (pixels), got {value!r}")

    @staticmethod
    def from_pose(
        azimuth,
        elevation,
        theta,
        distance,
        height: int,
        width: int,
        focal: float = FOCAL,
        principal=None,
        device: str | torch.device | None = None,
    ) -> Camera:
        """Build a camera from floats or tensors.

        Args:
            azimuth, elevation, theta, distance: radians / object units, floats or tensors of
                shape [] or [B] (tensors keep their autograd graph).
            height, width: image size in pixels.
            focal: pixels. The default is PASCAL3D+'s 3000 px of a full-resolution image, in which
                a unit object at distance 5 fills any small image: :meth:`framing` chooses the
                focal length for an image size and the fraction of it the object should fill.
            principal: (px, py) in pixels, [2] or [B, 2]; default the image centre.
            device: where every field goes (``.to``, differentiable); None: the azimuth's device
                (the CPU for a float). A CUDA device torch cannot use raises ValueError
                (ntdm.device.available_device).

        Returns:
            The camera; floats become tensors of the azimuth's dtype (float32 for a float).
        """
        a = _as_tensor(azimuth)
        if device is not None:
            a = a.to(available_device(device))
        if principal is None:
            principal = [width / 2.0, height / 2.0]
        return Camera(
            azimuth=a,
            elevation=_as_tensor(elevation, a).to(a.device),
            theta=_as_tensor(theta, a).to(a.device),
            distance=_as_tensor(distance, a).to(a.device),
            principal=_as_tensor(principal, a).to(a.device),
            height=int(height),
            width=int(width),
            focal=float(focal),
        )

    @staticmethod
    def framing(
        extent,
        height: int,
        width: int,
        fill: float = 0.5,
        azimuth=0.0,
        elevation=0.0,
        theta=0.0,
        distance=DISTANCE,
        device: str | torch.device | None = None,
    ) -> Camera:
        """A camera whose focal length makes an object span ``fill`` of the image's shorter side.

        The object is bounded by a sphere of radius ``r`` about its origin, which the camera looks
        at (principal point at the image centre). Seen from distance ``d`` that sphere's outline is
        a circle of radius ``rho = focal * r / sqrt(d^2 - r^2)`` pixels, so
        ``focal = fill * min(height, width) / 2 * sqrt(d^2 - r^2) / r`` makes its diameter
        ``fill * min(height, width)`` at any pose: the object itself covers that much or less.

        Args:
            extent: the bounding sphere's radius ``r`` (a positive number, object units), or the
                object's vertices ``[V, 3]`` (tensor or array), whose largest norm is ``r``.
            height, width: image size in pixels.
            fill: the outline's diameter as a fraction of ``min(height, width)``, in (0, 1]
                (0.5: a quarter of the pixels of a square image lie inside the outline's box).
            azimuth, elevation, theta: the pose in radians (PASCAL3D+ convention, floats or
                tensors of one batch shape).
            distance: camera distance in object units; must exceed ``r`` (floats only when
                ``extent`` is a radius: a batch of distances gives one focal length per image,
                which a ``Camera`` cannot hold, so it must be a single number).
            device: as :meth:`from_pose`.

        Returns:
            A :class:`Camera` of ``height x width`` pixels with that focal length.
        """
        if isinstance(extent, numbers.Real) and not isinstance(extent, bool):
            radius = float(extent)
        else:
            pts = _as_tensor(extent).detach()
            if pts.dim() != 2 or pts.shape[-1] != 3 or pts.shape[0] == 0:
                raise ValueError(f"Camera.framing: extent: expected a radius or vertices [V, 3], got shape {tuple(pts.shape)}")
            radius = float(pts.double().norm(dim=-1).max())
        if not math.isfinite(radius) or radius <= 0:
            raise ValueError(f"Camera.framing: extent: expected a positive finite radius, got {radius!r}")
        if isinstance(fill, bool) or not isinstance(fill, numbers.Real) or not 0 < fill <= 1:
            raise ValueError(f"Camera.framing: fill: expected a number in (0, 1], got {fill!r}")
        d = float(distance.detach()) if isinstance(distance, Tensor) and distance.numel() == 1 else distance
        if isinstance(d, bool) or not isinstance(d, numbers.Real) or not d > radius:
            raise ValueError(f"Camera.framing: distance: expected one number above the radius {radius:g}, got {distance!r}")
        focal = fill * min(height, width) / 2.0 * math.sqrt(d * d - radius * radius) / radius
        return Camera.from_pose(azimuth, elevation, theta, distance, height, width, focal=focal, device=device)

    @property
    def device(self) -> torch.device:
        """The device of the camera's tensors (the azimuth's; :meth:`to` puts them all there)."""
        return self.azimuth.device

    def to(self, device: str | torch.device) -> Camera:
        """The camera with every tensor field on ``device`` (the same object when all are there).

        Raises:
            ValueError: CUDA asked for and torch cannot use it (ntdm.device.available_device).
        """
        dev = available_device(device)

        def there(t: Tensor) -> bool:
            return t.device.type == dev.type and (dev.index is None or t.device.index == dev.index)

        moved = {name: getattr(self, name).to(dev) for name in TENSOR_FIELDS if not there(getattr(self, name))}
        return replace(self, **moved) if moved else self

    @property
    def batch_shape(self) -> torch.Size:
        return torch.broadcast_shapes(
            self.azimuth.shape, self.elevation.shape, self.theta.shape, self.distance.shape,
            self.principal.shape[:-1],
        )

    def rotation(self) -> Tensor:
        """Object-to-camera rotation ``R`` [..., 3, 3]."""
        return pose_rotation(self.azimuth, self.elevation, self.theta)

    def center(self) -> Tensor:
        """Camera centre ``C`` in the object frame [..., 3]."""
        return camera_center(self.azimuth, self.elevation, self.distance)

    def to_view(self, points: Tensor) -> Tensor:
        """Object points [..., N, 3] -> camera space ``R (X - C)`` [..., N, 3] (looks down -z)."""
        R = self.rotation()
        C = self.center()
        # Three multiply-adds per point, not a matmul: BLAS's parallel region waits for threads
        # that Dr.Jit's keep busy; docs/decisions/014-torch-one-thread-in-render-loops.md
        return ((points - C.unsqueeze(-2)).unsqueeze(-2) * R.unsqueeze(-3)).sum(-1)

    def project(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """Object points [..., N, 3] -> (pixels [..., N, 2] as (col, row), depth [..., N]).

        Depth is the distance along the viewing axis (``-P_z``), positive in front of the camera.
        """
        P = self.to_view(points)
        depth = -P[..., 2]
        px, py = self.principal[..., 0:1], self.principal[..., 1:2]
        col = px + self.focal * P[..., 0] / depth
        row = py - self.focal * P[..., 1] / depth
        return torch.stack([col, row], -1), depth

    def ray_directions(self) -> Tensor:
        """Unit ray directions through every pixel centre, object frame [..., H, W, 3]."""
        dev, dt = self.azimuth.device, self.azimuth.dtype
        rows = torch.arange(self.height, device=dev, dtype=dt) + 0.5
        cols = torch.arange(self.width, device=dev, dtype=dt) + 0.5
        r, c = torch.meshgrid(rows, cols, indexing="ij")
        px = self.principal[..., 0, None, None]
        py = self.principal[..., 1, None, None]
        d_cam = torch.stack(
            torch.broadcast_tensors((c - px) / self.focal, -(r - py) / self.focal, -torch.ones_like(r + px)),
            -1,
        )
        d_cam = d_cam / d_cam.norm(dim=-1, keepdim=True)
        R = self.rotation()  # camera = R object, so object = R^T camera
        return torch.einsum("...ij,...hwi->...hwj", R, d_cam)

    def scaled(self, factor: float) -> Camera:
        """The same camera for an image resized by ``factor`` (e.g. 1/8 for a stride-8 feature map)."""
        return replace(
            self,
            principal=self.principal * factor,
            focal=self.focal * factor,
            height=int(round(self.height * factor)),
            width=int(round(self.width * factor)),
        )

    def index(self, i: int) -> Camera:
        """Camera ``i`` of a batch."""
        shape = self.batch_shape
        return replace(
            self,
            azimuth=self.azimuth.expand(shape)[i],
            elevation=self.elevation.expand(shape)[i],
            theta=self.theta.expand(shape)[i],
            distance=self.distance.expand(shape)[i],
            principal=self.principal.expand(*shape, 2)[i],
        )

    def detach(self) -> Camera:
        return replace(
            self,
            azimuth=self.azimuth.detach(),
            elevation=self.elevation.detach(),
            theta=self.theta.detach(),
            distance=self.distance.detach(),
            principal=self.principal.detach(),
        )


def rotation_error_np(R_pred: np.ndarray, R_gt: np.ndarray) -> np.ndarray:
    """NumPy twin of :func:`rotation_error` for evaluation code working on arrays."""
    return to_numpy(rotation_error(torch.as_tensor(R_pred), torch.as_tensor(R_gt)))

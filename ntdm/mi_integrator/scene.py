"""The Mitsuba scene: one triangle mesh seen by a fixed pinhole sensor in the canonical camera frame.

Frame decision (see the package docstring): the object's vertices are moved into the camera
frame of an ``ntdm.camera.Camera`` in torch (``Camera.to_view``), so that gradients reach the
pose angles and the distance through torch autograd, while the Mitsuba sensor stays fixed at the
origin looking down -z with +y up (+x to the right). Only the intrinsics (focal, principal point,
image size) live in the sensor; they are plain numbers, never differentiated.

Principal point: Mitsuba's ``principal_point_offset_x/y`` are fractions of the film size measured
from the film centre, with the opposite sign to pixel coordinates in x (a positive x offset moves
the principal point left) and in y (a positive y offset moves it up); ``_offsets`` converts
(docs/conventions.md, "Inside the backends").
"""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from ntdm.io import to_list, to_numpy
from ntdm.renderer import TensorCache
from ntdm.variant import check_device, mitsuba

mi = mitsuba()
import drjit as dr  # noqa: E402 - after the variant is active (ntdm.variant configures libLLVM)

MESH_ID = "mesh"


def x_fov_degrees(focal: float, width: int) -> float:
    """Horizontal field of view of a pinhole of ``focal`` pixels over ``width`` pixels."""
    return math.degrees(2.0 * math.atan(0.5 * width / focal))


def _offsets(px: float, py: float, height: int, width: int) -> tuple[float, float]:
    return (0.5 * width - px) / width, (0.5 * height - py) / height


def sensor_dict(height: int, width: int, focal: float, principal: tuple[float, float]) -> dict:
    """A perspective sensor at the origin looking down -z, box-filtered ``height x width`` film."""
    ox, oy = _offsets(principal[0], principal[1], height, width)
    return {
        "type": "perspective",
        "fov": x_fov_degrees(focal, width),
        "fov_axis": "x",
        "principal_point_offset_x": ox,
        "principal_point_offset_y": oy,
        "near_clip": 1e-3,
        "far_clip": 1e5,
        "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 0], target=[0, 0, -1], up=[0, 1, 0]),
        "sampler": {"type": "independent", "sample_count": 1},
        "film": {
            "type": "hdrfilm",
            "width": int(width),
            "height": int(height),
            "rfilter": {"type": "box"},
            "sample_border": False,
            "pixel_format": "rgb",
        },
    }


def make_mesh(verts_cam: np.ndarray, faces: np.ndarray, name: str = "ntdm_mesh") -> "mi.Mesh":
    """A Mitsuba mesh with smooth vertex normals and no texcoords.

    Without texcoords ``si.uv`` holds the barycentrics (b1, b2) of vertices 1 and 2 of the hit
    face, which the integrator uses to interpolate its own per-vertex attributes.
    """
    mesh = mi.Mesh(name, len(verts_cam), len(faces), has_vertex_normals=True, has_vertex_texcoords=False)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.ascontiguousarray(verts_cam, dtype=np.float32).ravel())
    params["faces"] = mi.UInt32(np.ascontiguousarray(faces, dtype=np.uint32).ravel())
    params.update()
    return mesh


class MeshScene:
    """A scene of one mesh (fixed connectivity) and one sensor (changeable intrinsics).

    ``faces`` [F, 3] int; ``verts_cam`` [V, 3] initial camera-frame positions. Vertex positions
    are replaced per render with :meth:`set_vertices`; passing an AD-attached array makes the mesh
    a silhouette shape, so that the projective sampler sees its edges.
    """

    def __init__(self, verts_cam: np.ndarray, faces: np.ndarray, height: int, width: int, focal: float,
                 principal: tuple[float, float]):
        self.height, self.width = int(height), int(width)
        self.n_vertices, self.n_faces = int(len(verts_cam)), int(len(faces))
        self.faces_np = np.ascontiguousarray(faces, dtype=np.int64)
        self.scene = mi.load_dict({
            "type": "scene",
            "sensor": sensor_dict(height, width, focal, principal),
            MESH_ID: make_mesh(verts_cam, faces),
        })
        self.sensor = self.scene.sensors()[0]
        self.params = mi.traverse(self.scene)
        self.params.keep([f"{MESH_ID}.vertex_positions", f"{MESH_ID}.vertex_normals",
                          "sensor.x_fov", "sensor.principal_point_offset_x", "sensor.principal_point_offset_y"])
        self.faces = mi.UInt32(self.faces_np.astype(np.uint32).ravel())  # flat [3F], for attribute lookups
        self._intrinsics = (float(focal), float(principal[0]), float(principal[1]))
        self._state = 0
        self._next_state = 1
        self._faces_same = TensorCache(1)  # whether the faces tensor last compared equals this scene's faces
        self._faces_t: Tensor | None = None

    def set_intrinsics(self, focal: float, principal: tuple[float, float]) -> None:
        """Point the sensor's principal point and field of view at ``focal``/``principal`` (pixels)."""
        key = (float(focal), float(principal[0]), float(principal[1]))
        if key == self._intrinsics:
            return
        ox, oy = _offsets(key[1], key[2], self.height, self.width)
        self.params["sensor.x_fov"] = x_fov_degrees(key[0], self.width)
        self.params["sensor.principal_point_offset_x"] = ox
        self.params["sensor.principal_point_offset_y"] = oy
        self.params.update()
        self._intrinsics = key

    def set_vertices(self, verts_flat: "mi.Float") -> None:
        """Replace the vertex positions (flat [3V], camera frame); recomputes the normals and the
        acceleration structure, and gives the scene a new :attr:`state`."""
        self.params[f"{MESH_ID}.vertex_positions"] = verts_flat
        self.params.update()
        self._state, self._next_state = self._next_state, self._next_state + 1

    @property
    def state(self) -> int:
        """A number that changes whenever the vertices are set (or their AD graph is used up), so
        that a pass can tell whether the scene still holds the vertices it set."""
        return self._state

    def state_consumed(self) -> None:
        """Mark the current vertices' AD graph as about to be traversed (and freed)."""
        self._state, self._next_state = self._next_state, self._next_state + 1

    @property
    def vertex_normals(self) -> "mi.Float":
        """Flat [3V] smooth vertex normals, attached to the positions when those are."""
        return self.params[f"{MESH_ID}.vertex_normals"]

    def same_topology(self, n_vertices: int, faces: Tensor) -> bool:
        if n_vertices != self.n_vertices or faces.shape[0] != self.n_faces:
            return False
        return self._faces_same.get(faces, lambda: self._equal_faces(faces))

    def _equal_faces(self, faces: Tensor) -> bool:
        if self._faces_t is None or self._faces_t.device != faces.device:
            self._faces_t = torch.as_tensor(self.faces_np).to(faces.device)
        return bool(torch.equal(faces.detach().long(), self._faces_t))


def to_float(t: Tensor, name: str = "tensor") -> "mi.Float":
    """A detached torch tensor -> flat ``mi.Float`` (float32, C order), through DLPack (no numpy).

    The tensor must be on the active variant's device (ntdm.variant.check_device): a CUDA tensor
    with ``llvm_ad_rgb`` or a CPU tensor with ``cuda_ad_rgb`` raises ``DeviceMismatchError``.
    """
    check_device(t, name)
    return mi.Float(t.detach().to(torch.float32).contiguous().reshape(-1))


def canonical_camera_scene(verts_cam: Tensor, faces: Tensor, height: int, width: int, focal: float,
                           principal) -> MeshScene:
    """Build a :class:`MeshScene` from torch tensors (``principal`` as (px, py) pixels)."""
    p = to_list(torch.as_tensor(principal).double())
    return MeshScene(to_numpy(verts_cam), to_numpy(faces), height, width, focal, (p[0], p[1]))


__all__ = ["MeshScene", "canonical_camera_scene", "sensor_dict", "make_mesh", "to_float", "x_fov_degrees", "dr"]

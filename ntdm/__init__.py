"""ntdm: Neural Textured Deformable Meshes (Wang, Ma, Yuille, Kortylewski, WACV 2024).

Importing ntdm does not load Mitsuba or Dr.Jit; the rendering modules do, through
:mod:`ntdm.variant`, which first points Dr.Jit at a libLLVM >= 16.
"""
from ntdm.camera import Camera, pose_rotation, rotation_error
from ntdm.renderer import make_renderer

__all__ = ["Camera", "make_renderer", "pose_rotation", "rotation_error"]
__version__ = "0.1.0"

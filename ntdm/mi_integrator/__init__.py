"""The Mitsuba 3 / Dr.Jit feature renderer (backend ``"mitsuba"`` of ntdm.renderer).

Modules, in the order data flows through them:

- ``scene``: the Mitsuba scene: the mesh in the camera frame, a fixed pinhole sensor;
- ``shading_dr``: the shading model of ntdm.shading in Dr.Jit, function for function;
- ``integrator``: the registered integrator ``ntdm_features`` (features + coverage, the fused
  similarity integrand with its projective silhouette term, the G-buffer);
- ``bridge``: torch <-> Dr.Jit (DLPack, no numpy), custom autograd functions for the two outputs;
- ``renderer``: ``MitsubaRenderer`` / ``MitsubaSettings``, the ntdm.renderer interface.

Frame decision: vertices are transformed object -> camera frame in torch (``Camera.to_view``),
so that gradients reach the pose angles and the distance through torch autograd; the Mitsuba
sensor sits at the origin looking down -z. The object-frame bin rotations become ``R R_b R^T``
(also torch, also differentiated), the view-bin temperature an input of every pass. Outputs are
in the documented frames (docs/conventions.md): normals in the object frame, depth along the
viewing axis. Importing this package does not import Mitsuba; its modules do (through
ntdm.variant, which configures libLLVM first).
"""

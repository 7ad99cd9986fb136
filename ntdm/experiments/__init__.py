"""Experiments on the renderers: gradient checks and the backend comparison.

Above the backends (they render through ``ntdm.renderer.make_renderer``), below the commands:

- ``finite_diff``: the one central-difference harness (``check_gradient`` -> ``GradCheck``:
  fd, analytic, relative error per parameter; ``--grad-nodes``-style averaging of the analytic
  gradient over the difference's interval; Monte-Carlo estimates with standard errors);
- ``scenes``: the one generator of test meshes, smooth textures and smooth fields;
- ``gradcheck``: per-parameter vertex/pose checks of one backend (``ntdm gradcheck``);
- ``render_check``: a rendered feature image and one dL/dscale check (``ntdm render-check``);
- ``compare_backends``: forward agreement, gradient fidelity, sigma sweep and speed, Mitsuba vs
  raster (``ntdm compare-backends``), with ``report`` writing its markdown and plots.

Only the harness is imported here; the experiments load a renderer (Mitsuba) or matplotlib, so
they are imported by module: ``from ntdm.experiments.compare_backends import compare_backends``.
"""
from ntdm.experiments.finite_diff import GradCheck, central_difference, check_gradient, trapezoid_nodes

__all__ = ["GradCheck", "central_difference", "check_gradient", "trapezoid_nodes"]

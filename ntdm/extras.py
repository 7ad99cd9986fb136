"""The optional dependencies ("extras" of the package) and the error that names a missing one.

``pip install ntdm`` installs what rendering, training, inference and evaluation need; the
benchmark generator and the plots need more:

======== ================================================ ============================================
extra    packages                                         needed by
======== ================================================ ============================================
data     pybullet, manifold3d, scikit-image, scikit-learn ``ntdm make-data``, the demo's data stage
         and matplotlib (photos they ship)                (:mod:`ntdm.data.generate`)
plots    matplotlib                                       the PNG plots of ``ntdm evaluate`` and
                                                          ``ntdm compare-backends``
======== ================================================ ============================================
"""
from __future__ import annotations

import importlib.util

# extra -> (import name, distribution name) of each package it adds
EXTRAS: dict[str, tuple[tuple[str, str], ...]] = {
    "data": (("pybullet", "pybullet"), ("manifold3d", "manifold3d"), ("skimage", "scikit-image"),
             ("sklearn", "scikit-learn"), ("matplotlib", "matplotlib")),
    "plots": (("matplotlib", "matplotlib"),),
}


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the extra that installs it."""


def missing(extra: str) -> list[str]:
    """The distributions of ``extra`` that cannot be imported here (an empty list: all present)."""
    if extra not in EXTRAS:
        raise ValueError(f"extra: expected one of {sorted(EXTRAS)}, got {extra!r}")
    return [dist for module, dist in EXTRAS[extra] if importlib.util.find_spec(module) is None]


def require(extra: str, what: str) -> None:
    """Raise :class:`MissingExtraError` naming ``extra`` when any of its packages is missing.

    ``what`` says who needs it, e.g. ``"ntdm make-data"``.
    """
    gone = missing(extra)
    if gone:
        raise MissingExtraError(f"{what} needs ntdm's optional dependencies [{extra}] (missing: {', '.join(gone)}); "
                                f"install them with: pip install 'ntdm[{extra}]'")

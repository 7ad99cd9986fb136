"""Settings dataclasses whose fields validate themselves.

A field made with :func:`setting` carries a :class:`Check`; :func:`check_fields` (run by
:class:`Settings` on construction) tests every such field and raises one message form,
``"InferenceConfig.steps: expected an int >= 0, got -1"``. Checks across fields go into the
class's ``validate``. Every settings class of ntdm is built this way (the renderer backends',
inference, training, shape fitting, the demo), so a wrong value is refused where it is given,
with the same words everywhere.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import MISSING, field, fields
from typing import Any, Callable, NamedTuple


class Check(NamedTuple):
    """A setting's validity test and what the error says was expected."""

    ok: Callable[[Any], bool]
    expected: str


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _is_finite_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def _is_positive(v) -> bool:
    return _is_finite_number(v) and v > 0


def _is_positive_scalar(v) -> bool:
    from torch import Tensor

    if isinstance(v, Tensor):
        return v.is_floating_point() and v.numel() == 1 and _is_positive(float(v.detach()))
    return _is_positive(v)


BOOL = Check(lambda v: isinstance(v, bool), "a bool")
INT = Check(_is_int, "an int")
POSITIVE_INT = Check(lambda v: _is_int(v) and v >= 1, "a positive int")
NON_NEGATIVE_INT = Check(lambda v: _is_int(v) and v >= 0, "an int >= 0")
OPTIONAL_POSITIVE_INT = Check(lambda v: v is None or (_is_int(v) and v >= 1), "a positive int or None")
POSITIVE_NUMBER = Check(_is_positive, "a positive finite number")
NON_NEGATIVE_NUMBER = Check(lambda v: _is_finite_number(v) and v >= 0, "a finite number >= 0")
OPTIONAL_NON_NEGATIVE_NUMBER = Check(lambda v: v is None or (_is_finite_number(v) and v >= 0),
                                     "a finite number >= 0 or None")
PROBABILITY = Check(lambda v: _is_finite_number(v) and 0 <= v <= 1, "a probability in [0, 1]")
POSITIVE_SCALAR = Check(_is_positive_scalar,
                        "a positive finite number, or a one-element floating-point tensor holding one")


def ONE_OF(choices: tuple) -> Check:  # noqa: N802 - a Check constant made for the choices
    """The check of a setting that takes one of ``choices``."""
    return Check(lambda v: not isinstance(v, bool) and v in choices, f"one of {list(choices)}")


def ALL_OF(choices: tuple) -> Check:  # noqa: N802 - a Check constant made for the choices
    """The check of a setting that takes a sequence of names, each one of ``choices``."""
    return Check(lambda v: not isinstance(v, str) and all(x in choices for x in v),
                 f"a sequence of names from {list(choices)}")


def setting(default=MISSING, check: Check | None = None, *, default_factory=MISSING):
    """A settings field with its default (or ``default_factory``) and the :class:`Check` its
    value must pass."""
    return field(default=default, default_factory=default_factory, metadata={"check": check})


def check_fields(obj) -> None:
    """Raise ValueError ``"Class.name: expected X, got Y"`` for the first field of the dataclass
    ``obj`` whose value fails its :class:`Check`."""
    for f in fields(obj):
        check, value = f.metadata.get("check"), getattr(obj, f.name)
        if check is not None and not check.ok(value):
            raise ValueError(f"{type(obj).__name__}.{f.name}: expected {check.expected}, got {value!r}")


class Settings:
    """Base of a settings dataclass: every field checked on construction (:func:`check_fields`),
    then :meth:`validate` for the checks across fields."""

    def __post_init__(self) -> None:
        check_fields(self)
        self.validate()

    def validate(self) -> None:
        """Checks across fields (raise ValueError naming them); none by default."""

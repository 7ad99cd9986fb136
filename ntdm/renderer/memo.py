"""The one memo keyed by tensor identity: values derived from tensors, kept while those are the
same, unchanged tensors.

An optimisation renders the same faces, texture and feature map hundreds of times; checking,
converting or hashing them once per tensor version instead of once per call is what
:class:`TensorCache` is for (the input checks, the Mitsuba texels and pixel weights, the
augmented textures and the search maps' content digests all use it).
"""
from __future__ import annotations

import weakref
from typing import Any, Callable

from torch import Tensor


class TensorStamp:
    """What tells that a tensor is still the one seen before, without reading its values: the
    tensor itself (a weak reference, so that a new tensor at a reused address or ``id`` is not
    taken for it), its in-place version counter (``_version``), storage address, shape and dtype."""

    __slots__ = ("_ref", "_key")

    def __init__(self, t: Tensor) -> None:
        self._ref = weakref.ref(t)
        self._key = self._state(t)

    @staticmethod
    def _state(t: Tensor) -> tuple:
        return t._version, t.data_ptr(), t.shape, t.dtype, t.device

    def matches(self, t) -> bool:
        return isinstance(t, Tensor) and self._ref() is t and self._state(t) == self._key

    @property
    def gone(self) -> bool:
        """The tensor no longer exists."""
        return self._ref() is None


class _Entry:
    """One value and the stamps of the tensors (and the plain ``extra`` key) it was made for."""

    __slots__ = ("stamps", "extra", "value")

    def __init__(self, tensors: tuple, value, extra) -> None:
        self.stamps = tuple(TensorStamp(t) for t in tensors)
        self.extra, self.value = extra, value

    def holds(self, tensors: tuple, extra) -> bool:
        return (len(self.stamps) == len(tensors) > 0 and self.extra == extra
                and all(s.matches(t) for s, t in zip(self.stamps, tensors)))

    @property
    def gone(self) -> bool:
        """One of its tensors no longer exists (it can never hold again)."""
        return any(s.gone for s in self.stamps)


class TensorCache:
    """Values derived from a tensor (or a tuple of tensors) each, for up to ``capacity`` of them
    at once (the least recently used goes first), e.g. the fits of several categories, each
    step rendering every category's texture. An entry is reused while its tensors are the same,
    unchanged tensors (:class:`TensorStamp`) and dropped once one of them is gone."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity: expected >= 1, got {capacity}")
        self.capacity = int(capacity)
        self._entries: list[_Entry] = []

    def get(self, tensors: Tensor | tuple, make: Callable[[], Any], extra=None):
        """The value for ``tensors`` (and the plain key ``extra``), made by ``make()`` when not
        held (nothing is stored when ``make`` raises)."""
        key = tensors if isinstance(tensors, tuple) else (tensors,)
        for i, entry in enumerate(self._entries):
            if entry.holds(key, extra):
                self._entries.append(self._entries.pop(i))
                return entry.value
        value = make()
        self._entries = ([e for e in self._entries if not e.gone] + [_Entry(key, value, extra)])[-self.capacity:]
        return value

    def __len__(self) -> int:
        return len(self._entries)


class CheckOnce:
    """A value check of tensors (e.g. ``check_texture``), remembering the last arguments it passed.

    The finiteness scans cost more than a render at the paper's size (a texture of 7 x 256 x 256
    x 128 values; a 128 x 80 x 100 feature map), and inference renders one
    texture and one feature map hundreds of times: the tensor arguments are checked again only
    when one is another tensor or was changed in place, or when the other arguments differ. The
    last ``capacity`` argument sets that passed are remembered (:class:`TensorCache`), so a loop
    alternating between a few textures (the fits of several categories) scans each once.
    """

    def __init__(self, check: Callable[..., None], capacity: int = 16) -> None:
        self._check = check
        self._valid = TensorCache(capacity)

    def __call__(self, *args) -> None:
        tensors = tuple(a for a in args if isinstance(a, Tensor))
        rest = tuple(a for a in args if not isinstance(a, Tensor))
        self._valid.get(tensors, lambda: self._check(*args) or True, rest)

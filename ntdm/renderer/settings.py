"""The settings of a backend: a frozen dataclass of :func:`~ntdm.settings.setting` fields."""
from __future__ import annotations

from dataclasses import dataclass, fields

from ntdm.settings import Settings


@dataclass(frozen=True)
class BackendSettings(Settings):
    """Base of a backend's settings dataclass (frozen; fields made with ``ntdm.settings.setting``).

    Every field is validated on construction (``"RasterSettings.sigma: expected a positive finite
    number, got 0"``); ``validate`` adds checks across fields. A backend without settings uses
    this class.
    """

    @classmethod
    def from_kwargs(cls, **kwargs) -> BackendSettings:
        """The settings with ``kwargs`` replacing defaults; an unknown name is refused."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(kwargs) - known)
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown settings {unknown}; expected some of {sorted(known)}")
        return cls(**kwargs)

    def replaced(self, **kwargs) -> BackendSettings:
        """These settings with ``kwargs`` replaced (validated as :meth:`from_kwargs`)."""
        return self.from_kwargs(**{**{f.name: getattr(self, f.name) for f in fields(self)}, **kwargs})

"""Procedural textures of the domain-shift pipeline (ntdm.data.shift), evaluated in Dr.Jit.

Every texture here is a Mitsuba texture plugin written in Python and evaluated at each shading
point inside the render kernel: no image array, no photo, and none of the training pipeline's
generators (ntdm.data.photos: value noise, stripes, checker; photo crops). Patterns are solid
(3D, from the world position ``si.p``) or box-projected onto the plane that the surface normal
faces most, so that they need no uv and show no seam. Their own lattice noise is an integer hash
(``_hash``), not a random grid.

===================  ==========================================================================
plugin type          what it draws (colours ``a``, ``b``, ``c`` linear RGB)
===================  ==========================================================================
``shift_solid``      the plain colour ``a``
``shift_tiles``      tiles ``a`` (tinted per tile by ``jitter``) in grout ``b``; ``bond`` 0.5 is a
                     running bond, ``aspect`` the tile's width over its height
``shift_hexagons``   hexagonal cells ``a`` (tinted per cell) with borders ``b``
``shift_dots``       polka dots ``b`` of radius ``radius`` (in cells) on ``a``, jittered per cell
``shift_wood``       growth rings around the frame's z axis, light ``a`` and dark ``b``, with grain
``shift_marble``     turbulent veins ``b`` in ``a``
``shift_camo``       three-colour camouflage blotches (``a``, ``b``, ``c``) of hash noise
``shift_windows``    a facade: wall ``a`` with window panes ``b``, some lit ``c``
``shift_sky``        a sky for the ``constant`` emitter: zenith ``a``, horizon ``b``, ground ``c``
                     below the horizon, a sun glow ``glow`` around ``sun``
===================  ==========================================================================

Common parameters: ``scale`` (cells per unit length), ``rx``, ``ry``, ``rz`` (rows of the
rotation into the pattern's frame), ``offset`` (added after it), ``seed`` (int). Every value is
an opaque Dr.Jit variable, so that one kernel serves all values of a scene's structure.

``shift_sky`` reads the view direction from ``si.wi`` (world space for a ray that escaped, as
Mitsuba's environment lookups do); the ``constant`` emitter evaluates its radiance without a
direction when it samples itself, and then gets the mean sky colour: the visible sky is the
gradient, its light a uniform dome of the same mean.
"""
from __future__ import annotations

import math

from ntdm.variant import mitsuba

mi = mitsuba()
import drjit as dr  # noqa: E402

PATTERNS = ("tiles", "hexagons", "dots", "wood", "marble", "camo", "windows")
TEXTURE_TYPES = ("shift_solid",) + tuple(f"shift_{p}" for p in PATTERNS) + ("shift_sky",)
_SQRT3 = math.sqrt(3.0)
_K = [mi.UInt32(k) for k in (0x8DA6B343, 0xD8163841, 0xCB1AB31F, 0x7FEB352D, 0x846CA68B)]


# ---- Hash noise ----

def _u32(x):
    """Lattice coordinate (a float array) -> UInt32 bits of floor(x) (negatives wrap)."""
    return dr.reinterpret_array(mi.UInt32, mi.Int32(dr.floor(x)))


def _hash(i, j, k, seed):
    """Uniform [0, 1) per integer lattice point (UInt32 inputs; a murmur-style finaliser)."""
    i, j, k = (mi.UInt32(x) if isinstance(x, int) else x for x in (i, j, k))
    h = (i * _K[0]) ^ (j * _K[1]) ^ (k * _K[2]) ^ seed
    h = h ^ (h >> 16)
    h = h * _K[3]
    h = h ^ (h >> 15)
    h = h * _K[4]
    h = h ^ (h >> 16)
    return mi.Float(h >> 8) * (1.0 / 16777216.0)


def _lattice_noise(p, seed):
    """Trilinear value noise of the hashed lattice, smoothstep-faded, in [0, 1]."""
    c = dr.floor(p)
    f = p - c
    u = f * f * (3.0 - 2.0 * f)
    i, j, k = _u32(c.x), _u32(c.y), _u32(c.z)

    def h(a, b, d):
        return _hash(i + a, j + b, k + d, seed)

    x00 = dr.lerp(h(0, 0, 0), h(1, 0, 0), u.x)
    x10 = dr.lerp(h(0, 1, 0), h(1, 1, 0), u.x)
    x01 = dr.lerp(h(0, 0, 1), h(1, 0, 1), u.x)
    x11 = dr.lerp(h(0, 1, 1), h(1, 1, 1), u.x)
    return dr.lerp(dr.lerp(x00, x10, u.y), dr.lerp(x01, x11, u.y), u.z)


def _turbulence(p, seed, octaves: int = 3):
    """Fractal sum of :func:`_lattice_noise` (doubling frequency, halving amplitude), in [0, 1]."""
    total, amp, norm = mi.Float(0.0), 1.0, 0.0
    for o in range(octaves):
        total += amp * _lattice_noise(p * float(2 ** o), seed + 0x9E37 * (o + 1))
        norm += amp
        amp *= 0.5
    return total / norm


def _smoothstep(e0: float, e1: float, x):
    t = dr.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _fract(x):
    return x - dr.floor(x)


# ---- Plugins ----

def _vec(props, name: str, default) -> list[float]:
    return [float(v) for v in (props.get(name) if name in props else default)]


class _Pattern(mi.Texture):
    """Shared parameters and the pattern frame; a subclass implements ``_colour(si, q)``."""

    def __init__(self, props):
        mi.Texture.__init__(self, props)
        self.a = dr.opaque(mi.Color3f, _vec(props, "a", [0.5, 0.5, 0.5]))
        self.b = dr.opaque(mi.Color3f, _vec(props, "b", [0.1, 0.1, 0.1]))
        self.c = dr.opaque(mi.Color3f, _vec(props, "c", [0.9, 0.9, 0.9]))
        self.scale = dr.opaque(mi.Float, float(props.get("scale", 4.0)))
        self.rows = [dr.opaque(mi.Vector3f, _vec(props, r, d))
                     for r, d in (("rx", [1, 0, 0]), ("ry", [0, 1, 0]), ("rz", [0, 0, 1]))]
        self.offset = dr.opaque(mi.Vector3f, _vec(props, "offset", [0, 0, 0]))
        self.seed = dr.opaque(mi.UInt32, int(props.get("seed", 0)) & 0xFFFFFFFF)
        self.params = {k: dr.opaque(mi.Float, float(props.get(k, v))) for k, v in self.DEFAULTS.items()}
        self._mean = [(x + y) / 2 for x, y in zip(_vec(props, "a", [0.5] * 3), _vec(props, "b", [0.1] * 3))]

    DEFAULTS: dict[str, float] = {}

    def _frame(self, v):
        return mi.Vector3f(dr.dot(self.rows[0], v), dr.dot(self.rows[1], v), dr.dot(self.rows[2], v))

    def _planar(self, si, q):
        """Box projection: the two frame coordinates across the axis the normal faces most."""
        n = dr.abs(self._frame(si.n))
        on_z = (n.z >= n.x) & (n.z >= n.y)
        on_x = ~on_z & (n.x >= n.y)
        return dr.select(on_z | ~on_x, q.x, q.y), dr.select(on_z, q.y, q.z)

    def eval(self, si, active=True):
        q = (self._frame(mi.Vector3f(si.p)) + self.offset) * self.scale
        return self._colour(si, q)

    def eval_3(self, si, active=True):
        return self.eval(si, active)

    def eval_1(self, si, active=True):
        return mi.luminance(self.eval(si, active))

    def mean(self):
        return sum(self._mean) / 3.0

    def is_spatially_varying(self):
        return True

    def traverse(self, callback):
        pass


class Solid(_Pattern):
    def _colour(self, si, q):
        return mi.Color3f(self.a)

    def eval(self, si, active=True):
        return mi.Color3f(self.a)

    def is_spatially_varying(self):
        return False


class Tiles(_Pattern):
    DEFAULTS = {"grout": 0.06, "bond": 0.0, "aspect": 1.0, "jitter": 0.25}

    def _colour(self, si, q):
        u, v = self._planar(si, q)
        row = dr.floor(v)
        u = u / self.params["aspect"] + self.params["bond"] * row
        col = dr.floor(u)
        g = self.params["grout"]
        grout = (_fract(u) < g / self.params["aspect"]) | (_fract(v) < g)
        tint = 1.0 + self.params["jitter"] * (2.0 * _hash(_u32(col), _u32(row), 0, self.seed) - 1.0)
        return dr.select(grout, self.b, self.a * tint)


class Hexagons(_Pattern):
    DEFAULTS = {"border": 0.06, "jitter": 0.3}

    def _colour(self, si, q):
        u, v = self._planar(si, q)
        ax, ay = _fract(u) - 0.5, _fract(v / _SQRT3) * _SQRT3 - 0.5 * _SQRT3
        bx, by = _fract(u - 0.5) - 0.5, _fract((v - 0.5 * _SQRT3) / _SQRT3) * _SQRT3 - 0.5 * _SQRT3
        first = ax * ax + ay * ay < bx * bx + by * by
        gx, gy = dr.select(first, ax, bx), dr.select(first, ay, by)
        d = dr.maximum(dr.abs(gx), 0.5 * dr.abs(gx) + 0.5 * _SQRT3 * dr.abs(gy))  # 0.5 at the cell's edge
        cx, cy = dr.round(2.0 * (u - gx)), dr.round(2.0 * (v - gy) / _SQRT3)
        tint = 1.0 + self.params["jitter"] * (2.0 * _hash(_u32(cx), _u32(cy), 1, self.seed) - 1.0)
        return dr.select(d > 0.5 - self.params["border"], self.b, self.a * tint)


class Dots(_Pattern):
    DEFAULTS = {"radius": 0.3, "jitter": 0.15}

    def _colour(self, si, q):
        u, v = self._planar(si, q)
        i, j = _u32(u), _u32(v)
        j_u = self.params["jitter"] * (2.0 * _hash(i, j, 2, self.seed) - 1.0)
        j_v = self.params["jitter"] * (2.0 * _hash(i, j, 3, self.seed) - 1.0)
        du, dv = _fract(u) - 0.5 - j_u, _fract(v) - 0.5 - j_v
        r = self.params["radius"]
        return dr.select(du * du + dv * dv < r * r, self.b, self.a)


class Wood(_Pattern):
    DEFAULTS = {"rings": 6.0, "warp": 0.7}

    def _colour(self, si, q):
        r = dr.sqrt(q.x * q.x + q.y * q.y) * self.params["rings"] + self.params["warp"] * _turbulence(q, self.seed, 2)
        ring = _smoothstep(0.0, 0.8, _fract(r)) * (1.0 - _smoothstep(0.8, 1.0, _fract(r)))
        grain = _lattice_noise(mi.Vector3f(q.x * 24.0, q.y * 24.0, q.z * 1.5), self.seed + 7)
        return dr.lerp(self.b, self.a, ring) * (0.85 + 0.3 * grain)


class Marble(_Pattern):
    DEFAULTS = {"veins": 3.0, "turbulence": 5.0}

    def _colour(self, si, q):
        s = dr.sin(self.params["veins"] * q.x + self.params["turbulence"] * _turbulence(q, self.seed, 4))
        vein = 1.0 - dr.sqrt(dr.abs(s))  # thin dark lines where the sine crosses zero
        return dr.lerp(self.a, self.b, vein * vein)


class Camo(_Pattern):
    DEFAULTS = {"split": 0.45, "split2": 0.5}

    def _colour(self, si, q):
        n1 = _turbulence(q, self.seed, 3)
        n2 = _turbulence(q + 17.31, self.seed + 101, 2)
        return dr.select(n1 < self.params["split"], self.a, dr.select(n2 < self.params["split2"], self.b, self.c))


class Windows(_Pattern):
    DEFAULTS = {"margin": 0.22, "aspect": 1.4, "lit": 0.2}

    def _colour(self, si, q):
        u, v = self._planar(si, q)
        v = v / self.params["aspect"]
        m = self.params["margin"]
        pane = (_fract(u) > m) & (_fract(u) < 1.0 - m) & (_fract(v) > m) & (_fract(v) < 1.0 - m)
        lit = _hash(_u32(u), _u32(v), 4, self.seed) < self.params["lit"]
        return dr.select(pane, dr.select(lit, self.c, self.b), self.a)


class Sky(_Pattern):
    """Zenith ``a``, horizon ``b`` (``exponent`` shapes the gradient), ground haze ``c``, sun glow."""

    DEFAULTS = {"exponent": 0.5, "glow_size": 40.0}

    def __init__(self, props):
        super().__init__(props)
        self.sun = dr.opaque(mi.Vector3f, _vec(props, "sun", [0, 0, 1]))
        self.glow = dr.opaque(mi.Color3f, _vec(props, "glow", [0, 0, 0]))
        a, b, c = (_vec(props, k, d) for k, d in (("a", [0.5] * 3), ("b", [0.1] * 3), ("c", [0.9] * 3)))
        self._mean = [0.35 * x + 0.45 * y + 0.2 * z for x, y, z in zip(a, b, c)]
        self.average = dr.opaque(mi.Color3f, self._mean)

    def eval(self, si, active=True):
        d = -si.wi
        length = dr.norm(d)
        d = d / dr.maximum(length, 1e-12)
        up = dr.power(dr.clip(d.z, 0.0, 1.0), self.params["exponent"])
        sky = dr.lerp(self.b, self.a, up)
        sky += self.glow * dr.exp(self.params["glow_size"] * (dr.dot(d, self.sun) - 1.0))
        below = dr.lerp(self.b, self.c, _smoothstep(0.0, 0.08, -d.z))
        return dr.select(length > 0, dr.select(d.z >= 0, sky, below), self.average)

    def is_spatially_varying(self):
        return False


_CLASSES = {"shift_solid": Solid, "shift_tiles": Tiles, "shift_hexagons": Hexagons, "shift_dots": Dots,
            "shift_wood": Wood, "shift_marble": Marble, "shift_camo": Camo, "shift_windows": Windows,
            "shift_sky": Sky}
assert tuple(_CLASSES) == TEXTURE_TYPES
for _name, _cls in _CLASSES.items():
    mi.register_texture(_name, lambda props, cls=_cls: cls(props))

"""The ``ntdm_features`` integrator: neural feature textures with projective silhouette gradients.

.. list-table:: plugin parameters
   :header-rows: 1

   * - name
     - type
     - default
     - meaning
   * - ``spp``
     - int
     - 4
     - interior (continuous) samples per pixel
   * - ``sppp``
     - float
     - 0.5
     - primarily-visible silhouette samples per pixel of the image, fractions allowed (0 drops
       the silhouette term); ``round(H * W * sppp)`` samples in all
   * - ``stratify``
     - bool
     - true
     - stratify the silhouette samples over the silhouette (see :meth:`NTDMFeatureIntegrator._silhouette`)

What it renders, for a triangle mesh in the camera frame and the per-call inputs held in a
:class:`Shading` (texture ``Theta[b, q, q, C]``, background vector ``beta``, per-vertex surface
parameterisation, the bin rotations expressed in the camera frame, the view-bin temperature):

- ``render_features``: the pixel-averaged (box filter) feature image ``F'`` (``beta`` off the
  object) and the coverage, ``[H, W, C + 1]``, no derivatives. ``F' = sum_b alpha_b Theta_b(uv)``,
  ``alpha_b = softmax_b(T dot(d, R_b n))`` with smooth shading normals: the shading model of
  ntdm.shading, evaluated by its Dr.Jit mirror ntdm.mi_integrator.shading_dr.
- ``render_weighted``: the "fused" scalar integrand of render-and-compare. For per-pixel weight
  vectors ``w_p`` [C], off-object values ``c_p`` and gains ``g_p`` the integrand is
  ``g_p max(w_p . F'(x), c_p)`` (mode ``max``) or ``g_p w_p . F'(x)`` (``plain``) on the object and
  ``g_p c_p`` off it; with the coverage it gives ``[H, W, 2]``, AD-attached: the interior term
  comes from differentiating the ray intersection, the silhouette term from Mitsuba's projective
  sampling of primarily visible silhouette edges (``mi.ad.ProjectiveDetail``). With
  ``w = f`` (image features) and ``c = f . beta`` it is the NTDM similarity; with ``w`` the
  gradient of a loss w.r.t. the feature image and ``c = w . beta`` its adjoint gives exactly the
  vertex gradient of that loss through the feature image (linearity of the box filter), so every
  channel gets interior and silhouette gradients from one scalar channel.
- ``render_gbuffer``: uv, normal (camera frame), depth, face, hit at pixel centres, no derivatives.

Not handled: indirect (shadowing / reflected) silhouettes (there is no light transport), texture
derivatives (the texture and the image features are constants here), sensor derivatives (the
sensor is fixed; pose derivatives reach the vertices in torch), objects crossing the near plane.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ntdm.mi_integrator.shading_dr import surface_uv, texel_terms
from ntdm.variant import mitsuba

mi = mitsuba()
import drjit as dr  # noqa: E402

INTEGRATOR_NAME = "ntdm_features"
# Position (depth) and barycentrics (si.uv without texcoords) are all a pass needs from a hit.
RAY_FLAGS = mi.RayFlags.Minimal | mi.RayFlags.UV


@dataclass
class Shading:
    """Per-call shading inputs (Dr.Jit arrays, flat, C order).

    Fields::

        texels      [b*q*q*C'] the texture ``Theta[b, row=v, col=u, C]`` (detached), ``mi.Float`` or
                    ``mi.Float16``, its channels zero-padded to C' = ``stored_channels(C)`` (bridge.pad_channels)
        n_bins, size, channels  b, q, C (the texture's own channel count)
        rotations   [b*9] row-major camera-frame bin rotations ``M_b = R R_b R^T`` (may be attached)
        temperature [1] T of the view-bin softmax, a kernel parameter (attached when it is learned)
        background  [C] feature off the object
        surface     [V*k]: k = 3 template positions (polar uv per sample) or k = 2 per-vertex uv
        surface_dim k
        faces       [3F] vertex indices
        normals     [3V] smooth vertex normals (attached to the positions when those are)
    """

    texels: mi.Float
    n_bins: int
    size: int
    channels: int
    rotations: mi.Float
    temperature: mi.Float
    background: mi.Float
    surface: mi.Float
    surface_dim: int
    faces: mi.UInt32
    normals: mi.Float


@dataclass
class PixelWeights:
    """Per-pixel inputs of the fused integrand, flat in pixel order ``row * W + col``.

    weights [H*W*C'] the vectors ``w_p``, padded like the texels (C' = ``stored_channels(C)``);
    offset [H*W] the off-object values ``c_p``; gain [H*W] the factors ``g_p``; use_max:
    ``max(w.F', c - margin)`` on the object instead of ``w.F'``; margin >= 0 (a Python float).
    """

    weights: mi.Float
    offset: mi.Float
    gain: mi.Float
    use_max: bool
    margin: float = 0.0

    def compete(self, c: mi.Float) -> mi.Float:
        """What the object's value competes with at a pixel of off-object value ``c``."""
        return c - self.margin if self.margin else c


# ---- Surface attributes of a hit ----

def _interp(values: mi.Float, dim: int, faces: mi.UInt32, prim: mi.UInt32, b1: mi.Float, b2: mi.Float,
            active: mi.Bool) -> list:
    """Barycentric interpolation of a per-vertex attribute of ``dim`` components."""
    b0 = 1.0 - b1 - b2
    out = [mi.Float(0.0)] * dim
    for corner, w in enumerate((b0, b1, b2)):
        vi = dr.gather(mi.UInt32, faces, prim * 3 + corner, active)
        for k in range(dim):
            out[k] = dr.fma(w, dr.gather(mi.Float, values, vi * dim + k, active), out[k])
    return out


def hit_uv(sh: Shading, prim: mi.UInt32, b1: mi.Float, b2: mi.Float, active: mi.Bool) -> mi.Point2f:
    """Texture coordinates of a hit: ``shading_dr.surface_uv`` of the interpolated surface attribute."""
    return surface_uv(_interp(sh.surface, sh.surface_dim, sh.faces, prim, b1, b2, active))


def hit_normal(sh: Shading, prim: mi.UInt32, b1: mi.Float, b2: mi.Float, active: mi.Bool) -> mi.Vector3f:
    """Unit smooth shading normal (interpolated vertex normals), camera frame."""
    return dr.normalize(mi.Vector3f(*_interp(sh.normals, 3, sh.faces, prim, b1, b2, active)))


def silhouette_samples(height: int, width: int, sppp: float) -> int:
    """The silhouette pass's sample count for ``sppp`` samples per pixel of a ``height x width``
    image: ``round(H * W * sppp)``, at least one unless ``sppp`` is 0."""
    if sppp <= 0:
        return 0
    return max(1, int(round(height * width * float(sppp))))


def stored_channels(channels: int) -> int:
    """Channels of the texels and pixel weights as the integrator stores them: up to PACKET as
    they are, more rounded up to a multiple of PACKET with zero channels (bridge.pad_channels),
    so that the channel loops always run whole packets."""
    return channels if channels <= PACKET else -(-channels // PACKET) * PACKET


def channel_block(channels: int) -> int:
    """Channels per iteration of the symbolic channel loops over ``stored_channels(channels)``:
    PACKET, or all of them (one unrolled iteration) when there are at most PACKET."""
    return min(stored_channels(channels), PACKET)


# A symbolic loop over packets of channels traces one packet and runs it C / PACKET times in the
# kernel, where a pass unrolled over all C channels is traced and compiled anew on every call
# (docs/decisions/027-mitsuba-speed.md). Inference renders C + 1 channels (the clutter channel),
# so C is padded to whole packets rather than looped over its divisors (129 has none).
PACKET = 8
ONE_BELOW = 1.0 - 2.0 ** -24  # the largest float32 below 1
# How the feature pass adds samples into its image: atomic additions in place. Dr.Jit's automatic
# choice on the CPU gives each worker thread its own zeroed copy of the target and adds the copies
# up after the kernel: for the feature image (H x W x (C + 1) floats) a memset, a copy and a
# reduction of several times the image per scatter, for fewer kernels and no slower wall clock
# (docs/decisions/027-mitsuba-speed.md). Sums agree to float rounding, and their order is
# thread-dependent either way. The two-channel splats of the fused passes keep the automatic choice.
SPLAT = dr.ReduceMode.Direct


def _packet(source, index: mi.UInt32, k: int, active: mi.Bool) -> mi.ArrayXf:
    """``k`` consecutive entries of ``source`` per lane, starting at ``index * k``, as float32;
    float16 texels (``mi.Float16``) are widened in the kernel (half the memory traffic)."""
    if isinstance(source, mi.Float16):
        return mi.ArrayXf(dr.gather(mi.ArrayXf16, source, index, active, shape=(k, dr.width(index))))
    return dr.gather(mi.ArrayXf, source, index, active, shape=(k, dr.width(index)))


def texel_dots(sh: Shading, weights: mi.Float, pix: mi.UInt32, texels: list, active: mi.Bool) -> list:
    """``w_p . Theta[t_j]`` for every texel index ``t_j`` (weights flat [H*W*C'], pixel ``pix``),
    as a loop over blocks of channels (see :func:`channel_block`); detached."""
    k = channel_block(sh.channels)
    blocks = stored_channels(sh.channels) // k
    width = dr.width(pix)
    with dr.suspend_grad():
        w_base = pix * blocks
        t_base = [t * blocks for t in texels]

        def body(i, *acc):
            w = _packet(weights, w_base + i, k, active)
            return (i + 1, *[a + dr.sum(w * _packet(sh.texels, tb + i, k, active))
                             for tb, a in zip(t_base, acc)])

        state = (dr.zeros(mi.UInt32, width), *[dr.zeros(mi.Float, width) for _ in texels])
        if blocks == 1:
            return list(body(*state)[1:])
        out = dr.while_loop(state, lambda i, *acc: i < blocks, body, label="ntdm_texel_dots")
        return list(out[1:])


@dataclass
class Compacted:
    """The active lanes of a pass in a dense array: ``index`` [count] into the pass's lanes, in
    order; ``rank`` [lanes] each lane's place in it (valid where active); and (once computed)
    their texel dot products ``dots`` (4b ``mi.Float`` of width count)."""

    index: mi.UInt32
    rank: mi.UInt32
    count: int
    dots: list | None = None


def compact(active: mi.Bool) -> Compacted:
    """The lanes where ``active`` holds (``dr.compress``: evaluates ``active``)."""
    active = mi.Bool(active)
    index = dr.compress(active)
    return Compacted(index, dr.prefix_sum(mi.UInt32(active)), dr.width(index))


def hit_terms(sh: Shading, index: mi.UInt32, pix: mi.UInt32, prim: mi.UInt32, b1: mi.Float, b2: mi.Float,
              d: mi.Vector3f) -> tuple[mi.UInt32, list, list]:
    """For the lanes ``index`` of a pass (hits): their pixels and the 4b texel indices and
    coefficients of ``F' = sum_j a_j Theta[t_j]`` (``shading_dr.texel_terms``), dense."""
    prim_h = dr.gather(mi.UInt32, prim, index)
    b1_h, b2_h = dr.gather(mi.Float, b1, index), dr.gather(mi.Float, b2, index)
    uv = hit_uv(sh, prim_h, b1_h, b2_h, True)
    n = hit_normal(sh, prim_h, b1_h, b2_h, True)
    texels, coeffs = texel_terms(uv, n, dr.gather(mi.Vector3f, d, index), sh.rotations, sh.temperature, sh.size)
    return dr.gather(mi.UInt32, pix, index), texels, coeffs

# ---- The integrator ----

class NTDMFeatureIntegrator(mi.ad.integrators.common.ADIntegrator):
    """Neural-texture feature integrator; see the module docstring for the parameter table."""

    def __init__(self, props=mi.Properties()):
        super().__init__(props)
        self.spp = int(props.get("spp", 4))
        self.sppp = float(props.get("sppp", 0.5))
        self.stratify = bool(props.get("stratify", True))
        self.proj_detail = mi.ad.ProjectiveDetail(self)
        self.shading: Shading | None = None  # set per call by the bridge

    def to_string(self) -> str:
        return f"NTDMFeatureIntegrator[spp={self.spp}, sppp={self.sppp}, stratify={self.stratify}]"

    # ---- Ray generation shared by the passes ----

    @staticmethod
    def _primary_rays(sensor: mi.Sensor, spp: int, seed: int, jitter: bool):
        """``spp`` rays per pixel (pixel-major order), jittered in the pixel or through its centre.

        A square ``spp = k*k`` is stratified (one jittered sample per cell of a k x k grid): the
        coverage of an edge pixel then varies far less between seeds, which matters most for
        finite differences. Returns (ray, pixel index row*W + col).
        """
        W, H = (int(s) for s in sensor.film().crop_size())
        n = W * H * spp
        idx = dr.arange(mi.UInt32, n)
        pix = idx // spp
        col, row = pix % W, pix // W
        if jitter:
            # Opaque: a literal seed would be baked into the kernel and recompile it every call.
            rng = mi.PCG32(size=n, initstate=dr.opaque(mi.UInt64, seed), initseq=mi.UInt64(idx))
            off = mi.Point2f(rng.next_float32(), rng.next_float32())
            k = int(round(math.sqrt(spp)))
            if k * k == spp and k > 1:
                cell = idx % spp
                off = mi.Point2f((mi.Float(cell % k) + off.x) / k, (mi.Float(cell // k) + off.y) / k)
        else:
            off = mi.Point2f(0.5, 0.5)
        film_pos = mi.Point2f((mi.Float(col) + off.x) / W, (mi.Float(row) + off.y) / H)
        ray, _ = sensor.sample_ray(0.0, 0.0, film_pos, mi.Point2f(0.5))
        return ray, pix

    @staticmethod
    def _splat(buffer_size: int, pix: mi.UInt32, values: list, scale: float, active=True) -> mi.Float:
        """Sum ``values`` (K channels) per pixel into a flat [H*W*K] buffer, times ``scale``."""
        K = len(values)
        buf = dr.zeros(mi.Float, buffer_size * K)
        for k, v in enumerate(values):
            dr.scatter_reduce(dr.ReduceOp.Add, buf, v * scale, pix * K + k, active)
        return buf

    # ---- The fused integrand, shared by the interior and the silhouette passes ----

    def _weighted(self, sh: Shading, pw: PixelWeights, pix: mi.UInt32, hit: mi.Bool, prim: mi.UInt32,
                  b1: mi.Float, b2: mi.Float, d: mi.Vector3f,
                  dots: Compacted | None = None) -> tuple[mi.Float, Compacted]:
        """``g_p h(w_p . F'(x))`` on the object, ``g_p c_p`` off it; attached through the coefficients.

        The surface terms are evaluated on the hit lanes only, gathered into a dense array
        (:func:`compact`) and gathered back by rank: a SIMD packet pays for its inactive lanes, and the
        object covers a fraction of the samples (about a quarter at the paper default).
        Returns it and the :class:`Compacted` hit lanes with their 4b texel dot products
        ``w_p . Theta[t_j]``, which a later pass over the same samples and weights may pass back as
        ``dots`` instead of recomputing them.
        """
        c = dr.gather(mi.Float, pw.offset, pix)
        g = dr.gather(mi.Float, pw.gain, pix)
        off = g * c
        if dots is None:
            # Evaluate the hit attributes in the kernel that decides the hits: gathered one by one
            # below, each unevaluated one would re-run the intersection in a kernel of its own.
            dr.eval(hit, prim, b1, b2, d)
        lanes = compact(hit) if dots is None else dots
        if lanes.count == 0:
            return off, lanes
        pix_h, texels, coeffs = hit_terms(sh, lanes.index, pix, prim, b1, b2, d)
        if lanes.dots is None:
            with dr.suspend_grad():
                # The texel dot products carry no vertex derivative: evaluate them in their own kernel.
                lanes = Compacted(lanes.index, lanes.rank, lanes.count,
                                  texel_dots(sh, pw.weights, pix_h, texels, True))
                dr.schedule(lanes.dots)
        D = mi.Float(0.0)
        for a, s in zip(coeffs, lanes.dots):
            D = dr.fma(a, s, D)
        c_h = dr.gather(mi.Float, pw.offset, pix_h)
        g_h = dr.gather(mi.Float, pw.gain, pix_h)
        on = g_h * (dr.maximum(D, pw.compete(c_h)) if pw.use_max else D)
        # Back to every lane by a gather (not a scatter into the off-object values: a side effect
        # that the silhouette pass's AD graph read nondeterministically, before it had run).
        return dr.select(hit, dr.gather(mi.Float, on, lanes.rank, hit), off), lanes

    # ---- Passes ----

    def render_features(self, scene: mi.Scene, sensor: mi.Sensor, seed: int, spp: int | None = None) -> mi.TensorXf:
        """Detached feature image and coverage ``[H, W, C + 1]`` (pixel averages).

        The texels are gathered for the hit samples only (:func:`compact`); the background enters
        each pixel once, weighted by its share of missed samples."""
        sh = self.shading
        spp = spp or self.spp
        W, H = (int(s) for s in sensor.film().crop_size())
        with dr.suspend_grad():
            ray, pix = self._primary_rays(sensor, spp, seed, jitter=True)
            si = scene.ray_intersect(ray, RAY_FLAGS, True)
            hit = si.is_valid()
            C = sh.channels
            K = C + 1
            scale = 1.0 / spp
            buf = dr.zeros(mi.Float, W * H * K)
            dr.scatter_reduce(dr.ReduceOp.Add, buf, dr.select(hit, 1.0, 0.0) * scale, pix * K + C, mode=SPLAT)
            dr.eval(hit, si.prim_index, si.uv, ray.d)  # one intersection kernel (see _weighted)
            lanes = compact(hit)
            if lanes.count:
                pix_h, texels, coeffs = hit_terms(sh, lanes.index, pix, si.prim_index, si.uv.x, si.uv.y, -ray.d)
                k = channel_block(C)
                blocks = stored_channels(C) // k
                t_base = [t * blocks for t in texels]

                # One block of k channels per iteration (see channel_block): F' of the block,
                # splatted into the pixel's channels i*k .. i*k + k-1 (not the padding's).
                def body(i):
                    F = None
                    for tb, a in zip(t_base, coeffs):
                        term = _packet(sh.texels, tb + i, k, True) * a
                        F = term if F is None else F + term
                    for c in range(k):
                        channel = i * k + c
                        dr.scatter_reduce(dr.ReduceOp.Add, buf, F[c] * scale, pix_h * K + channel, channel < C,
                                          mode=SPLAT)
                    return (i + 1,)

                if blocks == 1:
                    body(mi.UInt32(0))
                else:
                    dr.while_loop((dr.zeros(mi.UInt32, lanes.count),), lambda i: i < blocks, body,
                                  label="ntdm_features")
            # The background, times each pixel's share of missed samples (1 - coverage).
            miss = dr.zeros(mi.Float, W * H)
            dr.scatter_reduce(dr.ReduceOp.Add, miss, dr.select(hit, 0.0, scale), pix, mode=SPLAT)
            entry = dr.arange(mi.UInt32, W * H * C)
            p, c = entry // C, entry % C
            # Every entry once: no two lanes meet, so no atomics and no per-thread copies.
            dr.scatter_reduce(dr.ReduceOp.Add, buf,
                              dr.gather(mi.Float, miss, p) * dr.gather(mi.Float, sh.background, c), p * K + c,
                              mode=dr.ReduceMode.NoConflicts)
            return mi.TensorXf(buf, shape=(H, W, K))

    def render_weighted(self, scene: mi.Scene, sensor: mi.Sensor, pw: PixelWeights, seed: int,
                        spp: int | None = None, sppp: float | None = None,
                        dots: Compacted | None = None) -> tuple[mi.TensorXf, Compacted]:
        """The fused integrand and the coverage ``[H, W, 2]``, attached to the vertex positions
        (interior + primarily visible silhouette terms) and to ``Shading.rotations``.

        Also returns the interior samples' hit lanes and texel dot products; pass them as ``dots``
        to a second pass with the same seed, spp, vertices and weights (``gain`` may differ) to
        skip both.
        """
        sh = self.shading
        spp = spp or self.spp
        sppp = self.sppp if sppp is None else sppp
        W, H = (int(s) for s in sensor.film().crop_size())

        # ---- Interior (continuous) term: differentiate the intersection of fixed rays ----
        with dr.suspend_grad():
            ray, pix = self._primary_rays(sensor, spp, seed, jitter=True)
        si = scene.ray_intersect(ray, RAY_FLAGS, True)
        hit = si.is_valid()
        value, dots = self._weighted(sh, pw, pix, hit, si.prim_index, si.uv.x, si.uv.y, -ray.d, dots)
        image = self._splat(W * H, pix, [value, dr.select(hit, 1.0, 0.0)], 1.0 / spp)

        # ---- Primarily visible silhouette (discontinuous) term ----
        n_sil = silhouette_samples(H, W, sppp)
        if n_sil > 0 and len(scene.silhouette_shapes()) > 0:
            image += self._silhouette(scene, sensor, pw, seed, n_sil)
        return mi.TensorXf(image, shape=(H, W, 2)), dots

    def _silhouette(self, scene: mi.Scene, sensor: mi.Sensor, pw: PixelWeights, seed: int,
                    n_samples: int) -> mi.Float:
        """Projective estimate of the boundary derivative of every pixel average; zero primal value.

        For a silhouette point with value jump ``dL = L_inside - L_outside`` (both channels) the
        pixel derivative is ``dL * (dx/dtheta . n) * J / pdf`` averaged over ``n_samples`` samples
        per unit film area; the film has ``H*W`` pixels, hence the factor ``H*W / n_samples``.

        With :attr:`stratify` the first sample dimension, which Mitsuba's sampler maps through the
        cumulative distribution of the silhouette edges (weighted by length), is stratified: sample
        ``i`` draws it uniformly in ``[i, i+1) / n``. Every edge then gets its expected share of
        the samples up to one, instead of a multinomial draw of them (unbiased: each stratum is
        sampled with density ``n`` over its ``1/n``), and consecutive lanes lie on the same or
        neighbouring edges, so their texel gathers share cache lines. scripts/silhouette_noise.py
        measures what this does to the estimator's noise.
        """
        sh = self.shading
        W, H = (int(s) for s in sensor.film().crop_size())
        with dr.suspend_grad():
            self.proj_detail.init_primarily_visible_silhouette(scene, sensor)
            # A stream of its own: the same seed must not reuse the interior pass's numbers.
            lane = dr.arange(mi.UInt32, n_samples)
            rng = mi.PCG32(size=n_samples, initstate=dr.opaque(mi.UInt64, seed ^ 0x5BD1E995),
                           initseq=mi.UInt64(lane) + (1 << 32))
            u = rng.next_float32()
            if self.stratify:
                # float32 (i + u) / n may round up to 1 for the last stratum: keep it below 1.
                u = dr.minimum((mi.Float(lane) + u) * (1.0 / n_samples), ONE_BELOW)
            sample2 = mi.Point2f(u, rng.next_float32())
            ss = self.proj_detail.sample_primarily_visible_silhouette(scene, mi.Point3f(0.0), sample2, True)
            active = ss.is_valid() & (ss.pdf > 0)
            J = self.proj_detail.sensor_jacobian(sensor, ss)

            # Visible from the sensor and inside the frustum, as in Mitsuba's stock estimator.
            ss_invert = mi.SilhouetteSample3f(ss)
            ss_invert.d = -ss_invert.d
            ray_test = ss_invert.spawn_ray()
            ray_test.maxt = dr.norm(ray_test.o) * (1.0 - mi.math.ShadowEpsilon)
            active &= ~scene.ray_test(ray_test, active)
            it = dr.zeros(mi.Interaction3f)
            it.p = ss.p
            ds, _ = sensor.sample_direction(it, mi.Point2f(0.0), active)
            col, row = mi.Int32(dr.floor(ds.uv.x)), mi.Int32(dr.floor(ds.uv.y))
            active &= (ds.pdf != 0) & (col >= 0) & (col < W) & (row >= 0) & (row < H)
            pix = mi.UInt32(dr.select(active, row * W + col, 0))

            # Inside: the silhouette point itself; outside: what the ray grazing past it sees.
            d_view = -ss.d
            inside, _ = self._weighted(sh, pw, pix, active, ss.prim_index, ss.uv.x, ss.uv.y, d_view)
            ray_bg = ss.spawn_ray()
            si_bg = scene.ray_intersect(ray_bg, RAY_FLAGS, False, active)
            hit_bg = si_bg.is_valid() & active
            outside, _ = self._weighted(sh, pw, pix, hit_bg, si_bg.prim_index, si_bg.uv.x, si_bg.uv.y, d_view)
            delta = [inside - outside, dr.select(hit_bg, 0.0, 1.0)]
            weight = J * dr.rcp(ss.pdf)

        # Normal motion of the silhouette point, attached to the vertex positions.
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.p = ss.p
        si.prim_index = ss.prim_index
        si.uv = ss.uv
        motion = dr.dot(ss.shape.differential_motion(dr.detach(si), active), ss.n)
        motion = motion - dr.detach(motion)
        values = [dL * weight * motion for dL in delta]
        return self._splat(W * H, pix, values, W * H / n_samples, active)

    def render_gbuffer(self, scene: mi.Scene, sensor: mi.Sensor, pw: PixelWeights | None = None) -> dict:
        """Pixel-centre G-buffer (camera frame), detached: hit, uv, normal, depth, face and, given
        ``pw``, the foreground decision ``hit & (w.F' > c)``. Flat arrays in pixel order."""
        sh = self.shading
        with dr.suspend_grad():
            ray, pix = self._primary_rays(sensor, 1, 0, jitter=False)
            si = scene.ray_intersect(ray, RAY_FLAGS, True)
            hit = si.is_valid()
            uv = hit_uv(sh, si.prim_index, si.uv.x, si.uv.y, hit)
            n = hit_normal(sh, si.prim_index, si.uv.x, si.uv.y, hit)
            out = {
                "hit": hit,
                "uv": mi.Point2f(dr.select(hit, uv.x, 0.0), dr.select(hit, uv.y, 0.0)),
                "normal": dr.select(hit, n, mi.Vector3f(0.0)),
                "depth": dr.select(hit, -si.p.z, 0.0),
                "face": dr.select(hit, mi.Int32(si.prim_index), -1),
            }
            if pw is not None:
                out["foreground"] = self._foreground(sh, pw, pix, hit, si, -ray.d)
            dr.eval(out)
            return out

    def render_foreground(self, scene: mi.Scene, sensor: mi.Sensor, pw: PixelWeights) -> mi.Bool:
        """The foreground decision of :meth:`render_gbuffer` alone (what the similarity verb
        returns), without the G-buffer's other attributes: flat [H*W] in pixel order, detached."""
        with dr.suspend_grad():
            ray, pix = self._primary_rays(sensor, 1, 0, jitter=False)
            si = scene.ray_intersect(ray, RAY_FLAGS, True)
            fg = self._foreground(self.shading, pw, pix, si.is_valid(), si, -ray.d)
            dr.eval(fg)
            return fg

    def _foreground(self, sh: Shading, pw: PixelWeights, pix: mi.UInt32, hit: mi.Bool, si, d: mi.Vector3f) -> mi.Bool:
        """``hit & (w.F' > c - margin)`` per lane: the object explains the pixel better than the background."""
        plain = PixelWeights(pw.weights, pw.offset, dr.full(mi.Float, 1.0, dr.width(pw.gain)), False)
        score, _ = self._weighted(sh, plain, pix, hit, si.prim_index, si.uv.x, si.uv.y, d)
        return hit & (score > pw.compete(dr.gather(mi.Float, pw.offset, pix)))

    # ---- Mitsuba's integrator interface (primal only) ----

    def render(self, scene: mi.Scene, sensor=0, seed: int = 0, spp: int = 0, develop: bool = True,
               evaluate: bool = True) -> mi.TensorXf:
        """``mi.render(scene, integrator=...)``: the feature image and coverage [H, W, C + 1].
        Derivatives go through ntdm.mi_integrator.bridge, which calls the passes above."""
        if self.shading is None:
            raise RuntimeError(f"{INTEGRATOR_NAME}: set .shading (texture, surface, rotations) before rendering")
        if isinstance(sensor, int):
            sensor = scene.sensors()[sensor]
        return self.render_features(scene, sensor, int(seed), spp or None)

    def render_forward(self, *args, **kwargs):
        raise NotImplementedError(f"{INTEGRATOR_NAME}: use ntdm.mi_integrator.bridge for derivatives")

    render_backward = render_forward


mi.register_integrator(INTEGRATOR_NAME, lambda props: NTDMFeatureIntegrator(props))

"""The backend contract of ntdm.renderer: settings, caches, the default similarity, a new backend.

- Settings are validated field by field with errors naming the backend and the field.
- The texture check is keyed on the tensor itself, not on its address: a new tensor where a
  checked one was is checked again (the Mitsuba backend's address-keyed check let a NaN texture
  through).
- The default similarity (``compose_similarity`` of ``render``) agrees with each backend's own
  fused pass: exactly (to float32 rounding) where the math says the two are one function (raster
  at one sample per pixel; ``"plain"`` mode; no sample on both sides of ``f.beta``), and never
  above it where the backend takes the max per sample inside a pixel average (Jensen: the max is
  convex).
- A backend in one file (tests/_nearest_backend.py) that implements ``render`` only is built by
  name through ``make_renderer``, ``ntdm.inference.models.Renderers`` and the training
  G-buffer code once registered with one line, and its default verbs equal the raster backend's
  hard forward (the same function of the vertices).
"""
import pytest
import torch
import torch.nn.functional as F
from _backends import available_backends
from _nearest_backend import NearestFaceRenderer

from ntdm.camera import Camera
from ntdm.raster import RasterSettings
from ntdm.renderer import (
    BackendRenderer,
    TensorCache,
    TensorStamp,
    checks,
    compose_similarity,
    make_renderer,
    register_backend,
    registry,
)
from ntdm.template import icosphere

H, W, C = 24, 30, 5
BACKENDS = available_backends()
MITSUBA = [b for b in BACKENDS if b != "raster"]


def _scene(seed: int = 0):
    t, f = icosphere(2)
    bump = 1.0 + 0.2 * torch.exp(-((t - torch.tensor([0.5, -0.7, 0.4])) ** 2).sum(-1) / 0.2)
    verts = t * bump[:, None] * torch.tensor([0.5, 0.4, 0.35])
    g = torch.Generator().manual_seed(seed)
    tex = F.interpolate(torch.randn(7, C, 4, 4, generator=g), size=(8, 8), mode="bilinear", align_corners=False)
    tex = F.normalize(tex.permute(0, 2, 3, 1), dim=-1).contiguous()
    fmap = F.normalize(torch.randn(C, H, W, generator=g), dim=0)
    beta = F.normalize(torch.randn(C, generator=g), dim=0)
    return dict(verts=verts, faces=f, template=t, texture=tex, feature_map=fmap, background=beta,
                weights=torch.rand(H, W, generator=g))


def _camera(azimuth=0.5, distance=5.0) -> Camera:
    return Camera.from_pose(azimuth, 0.3, 0.1, distance, H, W, focal=0.9 * W / (2 * 0.6 / 5.0),
                            principal=[W / 2 + 0.7, H / 2 - 0.4])


# ---- Settings ----

BAD_SETTINGS = [
    ("raster", "sigma", 0.0), ("raster", "gamma", float("inf")), ("raster", "faces_per_pixel", 0),
    ("raster", "supersample", 1.5), ("raster", "soft", 1), ("raster", "chunk", True),
    ("raster", "temperature", torch.ones(2)), ("raster", "temperature", float("nan")),
    ("mitsuba", "spp", 0), ("mitsuba", "sppp", -1), ("mitsuba", "sppp", -0.5), ("mitsuba", "sppp", float("nan")),
    ("mitsuba", "sppp", True), ("mitsuba", "stratify_silhouette", 1),
    ("mitsuba", "seed", 0.5), ("mitsuba", "vary_seed", "yes"),
    ("mitsuba", "temperature", torch.tensor(-1.0)), ("mitsuba", "temperature", 0),
]


@pytest.mark.parametrize("backend,name,value", BAD_SETTINGS,
                         ids=[f"{b}-{n}-{i}" for i, (b, n, _) in enumerate(BAD_SETTINGS)])
def test_a_bad_setting_is_refused_naming_backend_and_field(backend, name, value):
    if backend not in BACKENDS:
        pytest.skip("Mitsuba backend unavailable")
    with pytest.raises(ValueError, match=rf"^{backend.capitalize()}Settings\.{name}: expected .*, got "):
        make_renderer(backend, H, W, **{name: value})


@pytest.mark.parametrize("backend", BACKENDS)
def test_an_unknown_setting_is_named(backend):
    with pytest.raises(ValueError, match=r"^\w+Settings: unknown settings \['blur'\]; expected some of \["):
        make_renderer(backend, H, W, blur=1.0)


def test_a_settings_object_takes_replacements_and_must_be_the_backends_own():
    r = make_renderer("raster", H, W, RasterSettings(soft=False), supersample=2)
    assert r.settings == RasterSettings(soft=False, supersample=2)
    with pytest.raises(ValueError, match="^RasterSettings: unknown settings"):
        make_renderer("raster", H, W, RasterSettings(), spp=3)
    with pytest.raises(ValueError, match="^settings: expected a RasterSettings, got dict"):
        make_renderer("raster", H, W, {"soft": False})
    with pytest.raises(ValueError, match="^unknown renderer backend 'nearest'"):
        make_renderer("nearest", H, W)


# ---- Caches keyed by the tensor, not its address ----

def _on(storage: torch.UntypedStorage, n: int, fill: float | None = None) -> torch.Tensor:
    """A fresh float32 tensor object of n values on ``storage``: the same address every time."""
    t = torch.tensor([], dtype=torch.float32).set_(storage, 0, (n,))
    return t.normal_() if fill is None else t.fill_(fill)


def test_a_stamp_tells_a_new_tensor_at_the_same_address_and_version_from_the_old_one():
    storage = torch.UntypedStorage(4 * 64)
    a = _on(storage, 64)
    stamp, address, version = TensorStamp(a), a.data_ptr(), a._version
    assert stamp.matches(a)
    del a
    b = _on(storage, 64)
    assert (b.data_ptr(), b._version) == (address, version)  # what an address-keyed cache compared
    assert not stamp.matches(b) and stamp.gone
    cache, made = TensorCache(4), []

    def get(t, extra=None):
        return cache.get(t, lambda: made.append(t) or len(made), extra)

    assert get(b) == 1 and get(b) == 1  # held for the same tensor
    assert get(b.clone()) == 2 and get(b, extra="other key") == 3  # another tensor, another plain key
    b.add_(1.0)  # in place: a new version
    assert get(b) == 4


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_nan_texture_where_a_checked_texture_was_is_checked(backend):
    s = _scene()
    r = make_renderer(backend, H, W)
    storage = torch.UntypedStorage(4 * s["texture"].numel())
    tex = _on(storage, s["texture"].numel()).view(s["texture"].shape)
    r.render(s["verts"], s["faces"], s["template"], tex, _camera())
    del tex
    bad = _on(storage, s["texture"].numel(), fill=float("nan")).view(s["texture"].shape)
    with pytest.raises(ValueError, match="^texture: expected finite values"):
        r.render(s["verts"], s["faces"], s["template"], bad, _camera())


# ---- The default similarity against each backend's own ----

def _similarities(r, s, mode: str, own: bool):
    """(SimilarityOutput, gradients w.r.t. (azimuth, distance, vertex offset)) of the backend's own
    similarity or of the default composition of its render."""
    a, d = torch.tensor(0.5, requires_grad=True), torch.tensor(5.0, requires_grad=True)
    offset = torch.zeros(3, requires_grad=True)
    verts, cam = s["verts"] + offset, _camera(a, d)
    args = (verts, s["faces"], s["template"], s["texture"], cam)
    if own:
        out = r.similarity(*args, s["feature_map"], s["background"], mode=mode)
    else:
        out = compose_similarity(r.render(*args, s["background"]), s["feature_map"], s["background"], mode)
    grads = torch.autograd.grad((out.score * s["weights"]).sum(), (a, d, offset))
    return out, torch.cat([g.reshape(-1) for g in grads])


def _close(x: torch.Tensor, y: torch.Tensor, rel: float) -> bool:
    return float((x - y).norm()) <= rel * float(y.norm())


@pytest.mark.parametrize("mode", ["max", "plain"])
@pytest.mark.parametrize("soft", [True, False])
def test_raster_similarity_is_the_default_composition_at_one_sample_per_pixel(mode, soft):
    """``alpha max(x, c) + (1 - alpha) c = max(alpha x + (1 - alpha) c, c)``: one function of the
    vertices, so values and gradients agree to float32 rounding."""
    s = _scene()
    r = make_renderer("raster", H, W, soft=soft)
    own, g_own = _similarities(r, s, mode, own=True)
    comp, g_comp = _similarities(r, s, mode, own=False)
    assert torch.allclose(comp.score, own.score, atol=1e-6)
    assert torch.allclose(comp.loss, own.loss, atol=1e-6) and torch.equal(comp.mask, own.mask)
    assert _close(g_comp, g_own, 1e-5)
    # The foreground rule: f.F_obj > c, decided alike wherever the two are not within rounding.
    c = torch.einsum("chw,c->hw", s["feature_map"], s["background"])
    rendered = r.render(s["verts"], s["faces"], s["template"], s["texture"], _camera()).features
    f_dot = (s["feature_map"] * rendered).sum(0)
    clear = (f_dot - c).abs() > 1e-5
    assert torch.equal(comp.foreground[clear], own.foreground[clear]) and int(own.foreground.sum()) > 10


def test_supersampled_raster_takes_the_max_inside_the_pixel_average():
    s = _scene()
    r = make_renderer("raster", H, W, supersample=2, soft=False)
    own, _ = _similarities(r, s, "max", own=True)
    comp, _ = _similarities(r, s, "max", own=False)
    assert bool((own.score >= comp.score - 1e-6).all())
    assert float((own.score - comp.score).detach().max()) > 1e-3  # edge pixels where it matters
    plain_own, g_own = _similarities(r, s, "plain", own=True)
    plain_comp, g_comp = _similarities(r, s, "plain", own=False)
    assert torch.allclose(plain_comp.score, plain_own.score, atol=1e-6) and _close(g_comp, g_own, 1e-5)


@pytest.mark.parametrize("backend", MITSUBA)
def test_mitsuba_fused_similarity_agrees_with_the_composition_of_its_render(backend):
    """Same samples (vary_seed=False). Plain mode is linear in the samples: values and gradients
    equal to float32 rounding of the channel sums. Mode max equals plain, and so the composition,
    when every object sample beats the background (a constant image feature e, beta = -1.5 e:
    f.beta = -1.5 < -1 <= f.F'); with random features it is never below the composition.

    In the max case the reference is the plain composition: it equals max there, and the max
    composition has ties where it does not (an edge pixel whose estimate holds no object sample but
    a silhouette sample has F' = beta exactly, f.F' = c, and torch splits the gradient of a tied
    maximum in half; which pixels those are depends on the samples, so on the CPU's rounding)."""
    s = _scene()
    r = make_renderer(backend, H, W, spp=4, vary_seed=False)
    own, g_own = _similarities(r, s, "plain", own=True)
    comp, g_comp = _similarities(r, s, "plain", own=False)
    assert torch.allclose(comp.score, own.score, atol=1e-6) and torch.equal(comp.mask, own.mask)
    assert _close(g_comp, g_own, 1e-5)

    e = F.normalize(torch.randn(C, generator=torch.Generator().manual_seed(7)), dim=0)
    low = dict(s, feature_map=e[:, None, None].expand(C, H, W).contiguous(), background=-1.5 * e)
    own, g_own = _similarities(r, low, "max", own=True)
    comp, g_comp = _similarities(r, low, "plain", own=False)
    assert torch.allclose(comp.score, own.score, atol=1e-6) and _close(g_comp, g_own, 1e-5)

    own, _ = _similarities(r, s, "max", own=True)
    comp, _ = _similarities(r, s, "max", own=False)
    assert bool((own.score >= comp.score - 1e-5).all()) and float((own.score - comp.score).detach().max()) > 1e-3


# ---- A backend in one file, registered with one line ----

@pytest.fixture
def nearest(monkeypatch):
    monkeypatch.setattr(registry, "_BACKENDS", dict(registry._BACKENDS))  # undone after the test
    register_backend("nearest", NearestFaceRenderer)
    return "nearest"


def test_a_render_only_backend_renders_as_the_hard_raster(nearest):
    s = _scene()
    args = (s["verts"], s["faces"], s["template"], s["texture"], _camera(), s["background"])
    ours = make_renderer(nearest, H, W).render(*args)
    ref = make_renderer("raster", H, W, soft=False).render(*args)
    same = ours.face == ref.face
    assert int((~same).sum()) <= 2 and int((ours.face >= 0).sum()) > 100  # edge ties at most
    # Barycentrics from a ray cast vs from screen-space edge functions: float32 rounding (~1e-5 in
    # the normals), which the bin softmax (T = 5) amplifies fivefold.
    assert torch.allclose(ours.features[:, same], ref.features[:, same], atol=1e-4)
    for a, b in ((ours.mask, ref.mask), (ours.depth, ref.depth), (ours.uv, ref.uv), (ours.normal, ref.normal)):
        assert torch.allclose(a[same], b[same], atol=1e-4)


@pytest.mark.parametrize("mode", ["max", "plain"])
def test_a_render_only_backend_gets_the_similarity_and_gbuffer_of_the_contract(nearest, mode):
    """The default similarity of the ray cast equals the hard raster's own fused similarity, in
    value and in the (interior) gradient: the same function of pose and vertices."""
    s = _scene()
    r = make_renderer(nearest, H, W)
    assert type(r).similarity is BackendRenderer.similarity  # not overridden
    ours, g_ours = _similarities(r, s, mode, own=True)
    ref, g_ref = _similarities(make_renderer("raster", H, W, soft=False), s, mode, own=True)
    assert torch.allclose(ours.score, ref.score, atol=1e-4)  # as the features (see above)
    assert int((ours.foreground != ref.foreground).sum()) <= 2
    assert _close(g_ours, g_ref, 3e-4)
    gb = r.gbuffer(s["verts"], s["faces"], s["template"], _camera())
    gb_ref = make_renderer("raster", H, W).gbuffer(s["verts"], s["faces"], s["template"], _camera())
    assert int((gb.hit != gb_ref.hit).sum()) <= 2 and gb.hit.dtype == torch.bool


def test_a_registered_backend_is_built_by_name_by_inference_and_training(nearest):
    from _inference_fixtures import EllipsoidShapes

    from ntdm.inference.models import Renderers
    from ntdm.inference.objective import Objective, Target, augment_texture
    from ntdm.training.views import surface_view

    s = _scene()
    shapes = EllipsoidShapes("car", (0.5, 0.4, 0.35), torch.tensor([[0.1, 0.0, 0.0], [0.0, 0.2, 0.0]]))
    cam = _camera()
    target = Target(s["feature_map"], F.normalize(torch.randn(3, C), dim=1))
    verts = shapes(shapes.one_hot(1))
    objective = Objective(target)
    losses = [objective(Renderers(b, **o).get(H, W), verts, shapes.faces, shapes.template,
                        augment_texture(s["texture"]), cam).total
              for b, o in ((nearest, {}), ("raster", {"soft": False}))]
    assert abs(float(losses[0]) - float(losses[1])) < 1e-4
    views = [surface_view(make_renderer(b, H, W), shapes, 1, cam, 7, 5.0) for b in (nearest, "raster")]
    same = views[0].hit == views[1].hit
    assert int((~same).sum()) <= 2
    assert torch.allclose(views[0].alpha[same], views[1].alpha[same], atol=1e-5)


def test_a_registered_backend_has_the_shared_checks_and_batching(nearest):
    s = _scene()
    r = make_renderer(nearest, H, W)
    with pytest.raises(ValueError, match="^verts: expected finite values"):
        r.render(s["verts"] * float("nan"), s["faces"], s["template"], s["texture"], _camera())
    with pytest.raises(ValueError, match="^mode: expected one of"):
        r.similarity(s["verts"], s["faces"], s["template"], s["texture"], _camera(), s["feature_map"], s["background"],
                     mode="min")
    cams = Camera.from_pose(torch.tensor([0.5, -1.0]), 0.3, 0.1, 5.0, H, W, focal=_camera().focal)
    both = r.similarity(s["verts"], s["faces"], s["template"], s["texture"], cams, s["feature_map"], s["background"])
    one = r.similarity(s["verts"], s["faces"], s["template"], s["texture"], cams.index(1), s["feature_map"],
                       s["background"])
    assert both.score.shape == (2, H, W) and both.loss.shape == (2,)
    assert torch.allclose(both.score[1], one.score) and torch.allclose(both.loss[1], one.loss)


def test_render_loops_run_torch_on_the_threads_the_backend_asks_for():
    """The Mitsuba backend on the CPU asks for one torch thread inside its render loops (Dr.Jit's
    threads hold the cores); the setting is restored afterwards, also after an error; the raster
    backend leaves torch alone."""
    import pytest as _pytest

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        mitsuba = make_renderer("mitsuba", 8, 8)
        assert mitsuba.torch_threads == 1
        with mitsuba.loop_threads():
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 2
        with _pytest.raises(RuntimeError), mitsuba.loop_threads():
            raise RuntimeError("inside")
        assert torch.get_num_threads() == 2
        raster = make_renderer("raster", 8, 8)
        with raster.loop_threads():
            assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_mitsuba_verbs_and_their_backward_run_torch_on_one_cpu_thread(monkeypatch):
    """Inside render / similarity and their backward passes torch runs on the backend's one CPU
    thread (what loop_threads gives a loop), and the caller's setting is restored after."""
    from ntdm.mi_integrator import bridge

    seen = []
    for name in ("feature_image", "similarity_image", "_attached_vjp", "_backward"):
        real = getattr(bridge, name)

        def spy(*args, _real=real, _name=name, **kwargs):
            seen.append((_name, torch.get_num_threads()))
            return _real(*args, **kwargs)

        monkeypatch.setattr(bridge, name, spy)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        s = _scene()
        r = make_renderer("mitsuba", H, W)
        verts = s["verts"].clone().requires_grad_(True)
        r.render(verts, s["faces"], s["template"], s["texture"], _camera()).features.sum().backward()
        assert torch.get_num_threads() == 2
        out = r.similarity(verts, s["faces"], s["template"], s["texture"], _camera(), s["feature_map"], s["background"])
        out.loss.backward()
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    names = {n for n, _ in seen}
    assert {"feature_image", "similarity_image", "_attached_vjp", "_backward"} <= names
    assert all(threads == 1 for _, threads in seen), seen


def test_a_tensor_cache_holds_several_tensors_and_forgets_changed_or_gone_ones():
    cache, made = TensorCache(2), []

    def get(t, extra=None):
        return cache.get(t, lambda: made.append(t) or len(made), extra)

    a, b, c = torch.zeros(3), torch.ones(3), torch.full((3,), 2.0)
    assert [get(a), get(b), get(a), get(b)] == [1, 2, 1, 2]  # alternating: each made once
    assert get(a, extra="x") == 3  # another plain key is another entry
    assert get(a) == 4  # capacity 2: (a, no key) was the least recently used, so it went
    assert get(b) == 5
    b.add_(1)
    assert get(b) == 6  # changed in place: made again
    del c
    assert len(cache) == 2


def test_mitsuba_converts_each_of_alternating_textures_once(monkeypatch):
    """The fits of several categories alternate between their textures every step: each is
    converted to texels once (a paper-size texture takes longer than a render), and its values
    checked once."""
    from ntdm.mi_integrator import bridge

    conversions, scans = [], []
    real_texels = bridge.texels
    monkeypatch.setattr(bridge, "texels", lambda t, *a: conversions.append(t) or real_texels(t, *a))
    real_check = checks.check_texture
    monkeypatch.setattr(checks, "check_texture", lambda t, *a: scans.append(t) or real_check(t, *a))
    s = _scene()
    r = make_renderer("mitsuba", H, W)
    textures = [s["texture"], torch.flip(s["texture"], [0]).contiguous()]
    with torch.no_grad():
        outs = [r.render(s["verts"], s["faces"], s["template"], textures[i % 2], _camera()).features for i in range(6)]
    assert len(conversions) == 2 and len(scans) == 2
    assert not torch.allclose(outs[0], outs[1])  # the two textures do render differently


def test_augmented_textures_are_made_once_per_texture_version():
    from ntdm.inference.objective import augment_texture

    t = torch.randn(7, 4, 4, 3)
    a = augment_texture(t)
    assert augment_texture(t) is a and a.shape == (7, 4, 4, 4)
    assert torch.equal(a[..., :3], t) and bool((a[..., 3] == 0).all())
    t.mul_(2)
    b = augment_texture(t)
    assert b is not a and torch.equal(b[..., :3], t)
    g = torch.randn(7, 4, 4, 3, requires_grad=True)
    assert augment_texture(g) is not augment_texture(g)  # the caller's graph, every call


# ---- Optional capabilities, faces dtypes ----

@pytest.mark.parametrize("backend", BACKENDS)
def test_every_backend_answers_every_optional_capability(backend):
    """No caller asks a renderer what it has: reseed, restart_samples, common_samples,
    loop_threads and render_threads exist on every backend (no-ops where it has nothing to do),
    and inside common_samples two renders are the same."""
    s = _scene()
    r = make_renderer(backend, H, W)
    r.reseed(3)
    r.restart_samples()
    with r.loop_threads(), type(r).render_threads(1), r.common_samples():
        a = r.render(s["verts"], s["faces"], s["template"], s["texture"], _camera()).features
        b = r.render(s["verts"], s["faces"], s["template"], s["texture"], _camera()).features
    assert torch.equal(a, b)
    assert r.torch_threads in (None, 1)


@pytest.mark.parametrize("backend", BACKENDS)
def test_int32_faces_render_as_int64_faces(backend):
    """The contract takes int64 faces and converts int32 ones: the same render, bit for bit."""
    s = _scene()
    r = make_renderer(backend, H, W, **({} if backend == "raster" else {"vary_seed": False}))
    outs = [r.render(s["verts"], s["faces"].to(dtype), s["template"], s["texture"], _camera())
            for dtype in (torch.int64, torch.int32)]
    for a, b in zip(*outs):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match=r"^faces: expected an int64 \(or int32\) tensor, got torch.int16"):
        r.render(s["verts"], s["faces"].to(torch.int16), s["template"], s["texture"], _camera())

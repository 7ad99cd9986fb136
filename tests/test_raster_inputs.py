"""Bad input: the raster backend raises the same clear ValueErrors as the Mitsuba backend."""

import pytest
import torch
from _backends import INPUT_H, INPUT_W, available_backends, good_inputs

from ntdm.camera import Camera
from ntdm.renderer import make_renderer

H, W = INPUT_H, INPUT_W


@pytest.fixture(scope="module")
def good():
    return good_inputs()


def _with(good, **change):
    args = dict(good)
    args.update(change)
    return args


def _render(r, a):
    return r.render(a["verts"], a["faces"], a["template"], a["texture"], a["camera"])


def _similarity(r, a):
    return r.similarity(a["verts"], a["faces"], a["template"], a["texture"], a["camera"], a["feature_map"],
                        a["background"])


BAD = [
    ("verts", lambda g: dict(verts=g["verts"][:, :2])),
    ("verts", lambda g: dict(verts=g["verts"].clone().index_fill_(0, torch.tensor([0]), float("nan")))),
    ("faces", lambda g: dict(faces=g["faces"].float())),
    ("faces", lambda g: dict(faces=g["faces"] + 1000)),
    ("template", lambda g: dict(template=g["template"][:-1])),
    ("template", lambda g: dict(template=torch.full((g["verts"].shape[0], 2), 1.5))),
    ("texture", lambda g: dict(texture=torch.randn(7, 4, 5, 3))),
    ("texture", lambda g: dict(texture=torch.full((7, 4, 4, 3), float("inf")))),
    ("camera", lambda g: dict(camera=Camera.from_pose(0.2, 0.1, 0.0, 5.0, H + 1, W, focal=100.0))),
    ("camera.distance", lambda g: dict(camera=Camera.from_pose(0.2, 0.1, 0.0, -1.0, H, W, focal=100.0))),
]


@pytest.mark.parametrize("backend", available_backends())
@pytest.mark.parametrize("name,change", BAD, ids=[f"{n}-{i}" for i, (n, _) in enumerate(BAD)])
def test_bad_render_input_names_the_argument(backend, name, change, good):
    r = make_renderer(backend, H, W)
    with pytest.raises(ValueError, match=f"^{name}"):
        _render(r, _with(good, **change(good)))


@pytest.mark.parametrize("backend", available_backends())
def test_bad_similarity_input_names_the_argument(backend, good):
    r = make_renderer(backend, H, W)
    with pytest.raises(ValueError, match="^feature_map"):
        _similarity(r, _with(good, feature_map=torch.randn(3, H, W + 1)))
    with pytest.raises(ValueError, match="^background"):
        _similarity(r, _with(good, background=torch.randn(4)))
    with pytest.raises(ValueError, match="^texture"):
        _similarity(r, _with(good, texture=torch.randn(7, 4, 4, 5)))
    with pytest.raises(ValueError, match="mode"):
        r.similarity(good["verts"], good["faces"], good["template"], good["texture"], good["camera"],
                     good["feature_map"], good["background"], mode="min")


def test_batches_that_disagree_are_refused(good):
    r = make_renderer("raster", H, W)
    cams = Camera.from_pose(torch.zeros(3), torch.zeros(3), torch.zeros(3), torch.full((3,), 5.0), H, W, focal=100.0)
    with pytest.raises(ValueError, match="batch"):
        _render(r, _with(good, verts=good["verts"].expand(2, -1, -1), camera=cams))


@pytest.mark.parametrize("settings,field", [
    (dict(sigma=0.0), "sigma"), (dict(gamma=-1.0), "gamma"), (dict(faces_per_pixel=0), "faces_per_pixel"),
    (dict(supersample=0), "supersample"), (dict(soft="yes"), "soft"), (dict(blur=1.0), "blur"),
])
def test_bad_settings_are_refused_by_name(settings, field):
    with pytest.raises(ValueError, match=field):
        make_renderer("raster", H, W, **settings)


def test_a_texture_changed_in_place_is_checked_again(good):
    r = make_renderer("raster", H, W)
    tex = good["texture"].clone()
    _render(r, _with(good, texture=tex))
    tex[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="^texture"):
        _render(r, _with(good, texture=tex))

"""The CAD catalogue (ntdm.data.cad): enough subtypes per category, instances that build watertight,
deterministically and differently, subtypes that differ in structure more than instances differ
in proportion, and the order of CAD indices in a CadLayout (known answers)."""
from __future__ import annotations

import functools
import itertools

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from ntdm.data.cad import (
    CATEGORIES,
    ROLE_HELDOUT_INSTANCE,
    ROLE_HELDOUT_SUBTYPE,
    ROLE_TRAIN,
    SUBTYPES,
    CadEntry,
    CadLayout,
    build_instance,
)
from ntdm.data.cad.catalog import fuse
from ntdm.data.cad.primitives import box, hull
from ntdm.data.cad.sheet import render_parts

PASCAL3D_CATEGORIES = ("aeroplane", "bicycle", "boat", "bottle", "bus", "car", "chair", "diningtable", "motorbike",
                       "sofa", "train", "tvmonitor")
MIN_SUBTYPES = {"car": 8, "aeroplane": 6}  # issue 35: about 8-10 cars, 6-8 aeroplanes, at least 4 elsewhere
SEED = 0
SAMPLES = 2000  # surface points per mesh for the Chamfer distance
CASES = [(c, s.name) for c in CATEGORIES for s in SUBTYPES[c]]


@functools.lru_cache(maxsize=None)
def _mesh(category: str, subtype: str, instance: int) -> trimesh.Trimesh:
    return build_instance(category, subtype, instance, SEED)[0]


@functools.lru_cache(maxsize=None)
def _points(category: str, subtype: str, instance: int) -> np.ndarray:
    return trimesh.sample.sample_surface(_mesh(category, subtype, instance), SAMPLES, seed=0)[0]


def chamfer(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric mean nearest-neighbour distance between point sets [N, 3] (object units: the
    longest extent is 1)."""
    return 0.5 * float(cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


# ---- the catalogue ----

def test_the_catalogue_has_the_pascal3d_categories():
    assert CATEGORIES == PASCAL3D_CATEGORIES


@pytest.mark.parametrize("category", CATEGORIES)
def test_every_category_has_enough_subtypes_with_distinct_names_and_descriptions(category):
    subs = SUBTYPES[category]
    assert len(subs) >= MIN_SUBTYPES.get(category, 4)
    names = [s.name for s in subs]
    descriptions = [s.description for s in subs]
    assert len(set(names)) == len(names)
    assert len(set(descriptions)) == len(descriptions)
    for s in subs:  # a whole sentence on the first line: the docs show that line alone
        assert s.build.__doc__ and len(s.description) > 20 and s.description.endswith("."), s.name


@pytest.mark.parametrize(("category", "subtype"), CASES)
def test_instances_are_watertight_normalised_deterministic_and_differ(category, subtype):
    meshes = [_mesh(category, subtype, i) for i in range(3)]
    for m in meshes:
        assert m.is_watertight
        assert max(m.extents) == pytest.approx(1.0, abs=1e-6)
        np.testing.assert_allclose(m.bounds.mean(0), 0.0, atol=1e-6)
    again = build_instance(category, subtype, 1, SEED)[0]  # a fresh build, not the cached one
    np.testing.assert_array_equal(again.vertices, meshes[1].vertices)
    np.testing.assert_array_equal(again.faces, meshes[1].faces)
    for i, j in itertools.combinations(range(3), 2):  # 1e-3: a quarter of the smallest spread at seed 0 (0.0044)
        assert chamfer(_points(category, subtype, i), _points(category, subtype, j)) > 1e-3, (i, j)


@pytest.mark.parametrize("category", CATEGORIES)
def test_subtypes_differ_more_from_each_other_than_instances_of_one_subtype(category):
    """Instance 0 of two subtypes lies further apart (Chamfer distance) than instances 0 and 1 of
    either subtype, for at least three quarters of the pairs, and never closer than 1 % of the
    longest extent. (At seed 0, 191 of the 199 pairs are further apart; the other 8 pair the three
    designs whose proportions vary most, light_aircraft, cabin_cruiser and wine_bottle; the
    closest two subtypes are 0.016 apart.)"""
    names = [s.name for s in SUBTYPES[category]]
    within = {n: chamfer(_points(category, n, 0), _points(category, n, 1)) for n in names}
    apart = {(a, b): chamfer(_points(category, a, 0), _points(category, b, 0))
             for a, b in itertools.combinations(names, 2)}
    closer = [(a, b) for (a, b), d in apart.items() if d <= max(within[a], within[b])]
    assert len(closer) <= 0.25 * len(apart), closer
    assert min(apart.values()) > 0.01, min(apart, key=apart.get)


# ---- fusing parts ----

def test_fuse_refuses_an_open_part():
    closed = box([1, 1, 1], [0, 0, 0])
    open_box = trimesh.Trimesh(closed.vertices, closed.faces[:-2], process=False)
    with pytest.raises(RuntimeError, match=r"part 1 \(trim\) is not a closed mesh"):
        fuse([(closed, "body"), (open_box, "trim")])


def test_fuse_refuses_an_inside_out_part():
    b = box([1, 1, 1], [0, 0, 0])
    inverted = trimesh.Trimesh(b.vertices, b.faces[:, ::-1], process=False)
    with pytest.raises(RuntimeError, match=r"part 0 \(body\) encloses no volume"):
        fuse([(inverted, "body")])


def test_fuse_joins_overlapping_parts_into_one_solid():
    a, b = box([1, 1, 1], [0, 0, 0]), box([1, 1, 1], [0.5, 0, 0])
    solid = fuse([(a, "body"), (b, "metal")])
    assert solid.is_watertight
    assert solid.volume == pytest.approx(1.5, rel=1e-6)


def test_hull_refuses_coplanar_points():
    with pytest.raises(ValueError, match="coplanar"):
        hull([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0.5, 0.5, 0]])


# ---- the layout of CAD indices ----

def test_layout_lists_training_instances_then_heldout_instances_then_heldout_subtypes():
    layout = CadLayout(instances=2, heldout_instances=1, heldout_subtypes=1, train_subtypes=2)
    assert layout.entries("sofa") == [
        CadEntry(1, "classic_sofa", 0, ROLE_TRAIN),
        CadEntry(2, "classic_sofa", 1, ROLE_TRAIN),
        CadEntry(3, "corner_sofa", 0, ROLE_TRAIN),
        CadEntry(4, "corner_sofa", 1, ROLE_TRAIN),
        CadEntry(5, "classic_sofa", 2, ROLE_HELDOUT_INSTANCE),
        CadEntry(6, "corner_sofa", 2, ROLE_HELDOUT_INSTANCE),
        CadEntry(7, "chesterfield", 0, ROLE_HELDOUT_SUBTYPE),
        CadEntry(8, "chesterfield", 1, ROLE_HELDOUT_SUBTYPE),
    ]


def test_default_layout_trains_on_all_but_the_last_subtype():
    layout = CadLayout()  # 2 training instances, 1 held-out instance per training subtype, 1 held-out subtype
    n = len(SUBTYPES["car"])
    assert layout.indices("car", ROLE_TRAIN) == list(range(1, 2 * (n - 1) + 1))
    assert layout.indices("car", ROLE_HELDOUT_INSTANCE) == list(range(2 * (n - 1) + 1, 3 * (n - 1) + 1))
    assert layout.indices("car", ROLE_HELDOUT_SUBTYPE) == [3 * (n - 1) + 1, 3 * (n - 1) + 2]
    assert {e.subtype for e in layout.entries("car") if e.role == ROLE_HELDOUT_SUBTYPE} == {SUBTYPES["car"][-1].name}


def test_layout_refuses_to_hold_out_every_subtype():
    n = len(SUBTYPES["train"])
    with pytest.raises(ValueError, match="leaves none to train on"):
        CadLayout(heldout_subtypes=n).validate(["train"])


# ---- the picture sheet ----

def test_render_parts_draws_the_object_on_white():
    img = render_parts([(box([0.6, 0.6, 0.6], [0, 0, 0]), "body")], size=32, supersample=1)
    assert img.shape == (32, 32, 3) and img.dtype == np.uint8
    assert (img[0, 0] == 255).all() and (img[16, 16] < 250).any()

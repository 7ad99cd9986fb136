"""The catalogue of CAD subtypes per category, which CAD index is which instance, and the builder.

PASCAL3D+ gives each category several CAD subtypes (about ten cars: sedan, hatchback, SUV, ...),
and the paper starts its shape latents from one per subtype. Here every subtype is a builder
``rng -> [(mesh, role)]`` that draws one instance with random proportions; a category's subtypes
differ in structure, its instances in proportion.

:class:`CadLayout` says which instances a data set has and what each may be used for:

- ``instances`` training instances of every training subtype: the CAD models that shape fitting
  and training see, and the images of the train, val, test and shift splits;
- ``heldout_instances`` more instances of every training subtype: only the OOD ``shape`` images;
- the last ``heldout_subtypes`` subtypes of the catalogue (the catalogue lists its held-out
  subtype last): only the OOD ``subtype`` images, ``instances`` of each.

CAD indices are 1-based and in that order (training instances subtype by subtype, then the held-out
instances, then the held-out subtypes), so the training models are ``1..n`` and a shape model's
one-hot latents (ntdm.geometry) index them as PASCAL3D+'s ``cad_index`` does.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh

from ntdm.data.cad import aeroplanes, boats, bottles, cars, furniture, screens, transit, two_wheelers
from ntdm.data.cad.primitives import Part

ROLE_TRAIN = "train"
ROLE_HELDOUT_INSTANCE = "heldout_instance"
ROLE_HELDOUT_SUBTYPE = "heldout_subtype"


@dataclass(frozen=True)
class Subtype:
    """One design of a category: ``build(rng)`` draws an instance's parts."""

    name: str
    build: Callable[[np.random.Generator], list[Part]]

    @property
    def description(self) -> str:
        """The first line of the builder's docstring."""
        return (self.build.__doc__ or self.name).strip().splitlines()[0]


def _subtypes(*builders) -> tuple[Subtype, ...]:
    return tuple(Subtype(b.__name__, b) for b in builders)


# Each category's subtypes; the last ``CadLayout.heldout_subtypes`` of them are held out.
SUBTYPES: dict[str, tuple[Subtype, ...]] = {
    "aeroplane": _subtypes(aeroplanes.airliner, aeroplanes.fighter, aeroplanes.light_aircraft, aeroplanes.glider,
                           aeroplanes.transport, aeroplanes.biplane, aeroplanes.turboprop, aeroplanes.business_jet),
    "bicycle": _subtypes(two_wheelers.hybrid_bike, two_wheelers.mountain_bike, two_wheelers.bmx, two_wheelers.tandem,
                         two_wheelers.city_bike, two_wheelers.road_bike),
    "boat": _subtypes(boats.cabin_cruiser, boats.sailboat, boats.rowboat, boats.ferry, boats.speedboat,
                      boats.fishing_boat),
    "bottle": _subtypes(bottles.wine_bottle, bottles.water_bottle, bottles.jug, bottles.spray_bottle,
                        bottles.liquor_bottle, bottles.beer_bottle),
    "bus": _subtypes(transit.city_bus, transit.double_decker, transit.minibus, transit.school_bus,
                     transit.articulated_bus, transit.coach),
    "car": _subtypes(cars.sedan, cars.hatchback, cars.suv, cars.minivan, cars.pickup, cars.sports, cars.jeep,
                     cars.microcar, cars.wagon),
    "chair": _subtypes(furniture.dining_chair, furniture.office_chair, furniture.bar_stool, furniture.armchair,
                       furniture.folding_chair, furniture.rocking_chair),
    "diningtable": _subtypes(furniture.rectangular_table, furniture.pedestal_table, furniture.trestle_table,
                             furniture.picnic_table, furniture.oval_table),
    "motorbike": _subtypes(two_wheelers.standard, two_wheelers.cruiser, two_wheelers.scooter, two_wheelers.dirt_bike,
                           two_wheelers.touring_bike, two_wheelers.sport_bike),
    "sofa": _subtypes(furniture.classic_sofa, furniture.corner_sofa, furniture.chaise_longue, furniture.armless_sofa,
                      furniture.chesterfield),
    "train": _subtypes(transit.commuter_train, transit.high_speed_train, transit.steam_locomotive,
                       transit.diesel_locomotive, transit.tram),
    "tvmonitor": _subtypes(screens.pedestal_screen, screens.crt_tv, screens.arm_monitor, screens.wall_tv,
                           screens.curved_monitor, screens.feet_tv),
}
CATEGORIES = tuple(sorted(SUBTYPES))
# Real meshes from installed packages: the first training instance of the category's first subtype.
SHIPPED = {"bicycle": two_wheelers.pybullet_bicycle}


@dataclass(frozen=True)
class CadEntry:
    """What one CAD index of a category is."""

    cad_index: int  # 1-based, as PASCAL3D+
    subtype: str
    instance: int  # 0-based within its subtype (training instances first)
    role: str  # ROLE_TRAIN, ROLE_HELDOUT_INSTANCE or ROLE_HELDOUT_SUBTYPE


@dataclass(frozen=True)
class CadLayout:
    """How many instances of which subtypes a data set builds (see the module docstring)."""

    instances: int = 2  # training instances per training subtype
    heldout_instances: int = 1  # more instances per training subtype, for the OOD "shape" images only
    heldout_subtypes: int = 1  # the catalogue's last subtypes, for the OOD "subtype" images only
    train_subtypes: int | None = None  # the first this many of the other subtypes (None: all of them)

    def validate(self, categories) -> None:
        if self.instances < 1 or self.heldout_instances < 0 or self.heldout_subtypes < 0:
            raise ValueError(f"CAD layout: expected instances >= 1, heldout_instances >= 0, heldout_subtypes >= 0; "
                             f"got {self.instances}, {self.heldout_instances}, {self.heldout_subtypes}")
        if self.train_subtypes is not None and self.train_subtypes < 1:
            raise ValueError(f"train_subtypes: expected None or >= 1, got {self.train_subtypes}")
        for c in categories:
            n = len(SUBTYPES[c])
            if n - self.heldout_subtypes < 1:
                raise ValueError(f"heldout_subtypes: category {c!r} has {n} subtype(s) "
                                 f"({', '.join(s.name for s in SUBTYPES[c])}); holding out {self.heldout_subtypes} "
                                 f"leaves none to train on")

    def subtype_split(self, category: str) -> tuple[list[int], list[int]]:
        """(training, held-out) subtype positions in the category's catalogue."""
        n = len(SUBTYPES[category])
        held = list(range(n - self.heldout_subtypes, n))
        train = list(range(n - self.heldout_subtypes))
        if self.train_subtypes is not None:
            train = train[: self.train_subtypes]
        return train, held

    def entries(self, category: str) -> list[CadEntry]:
        """Every CAD index of ``category`` in order (training, held-out instances, held-out subtypes)."""
        if category not in SUBTYPES:
            raise ValueError(f"category: expected one of {list(CATEGORIES)}, got {category!r}")
        train, held = self.subtype_split(category)
        names = [s.name for s in SUBTYPES[category]]
        rows = [(names[t], i, ROLE_TRAIN) for t in train for i in range(self.instances)]
        rows += [(names[t], self.instances + i, ROLE_HELDOUT_INSTANCE) for t in train
                 for i in range(self.heldout_instances)]
        rows += [(names[t], i, ROLE_HELDOUT_SUBTYPE) for t in held for i in range(self.instances)]
        return [CadEntry(k + 1, name, inst, role) for k, (name, inst, role) in enumerate(rows)]

    def indices(self, category: str, role: str) -> list[int]:
        """The CAD indices of ``category`` with ``role``."""
        return [e.cad_index for e in self.entries(category) if e.role == role]


@dataclass
class CadModel:
    """One CAD instance: the fused watertight ``mesh`` and its ``parts`` [(mesh, role)]."""

    category: str
    cad_index: int  # 1-based, as PASCAL3D+
    mesh: trimesh.Trimesh
    parts: list[Part]
    subtype: str = ""


def normalise(parts: list[Part]) -> list[Part]:
    """Centre on the bounding box, longest extent 1 (the PASCAL3D+ frame)."""
    lo = np.min([p.bounds[0] for p, _ in parts], 0)
    hi = np.max([p.bounds[1] for p, _ in parts], 0)
    s = 1.0 / float((hi - lo).max())
    c = (lo + hi) / 2
    return [(trimesh.Trimesh((np.asarray(p.vertices) - c) * s, np.asarray(p.faces), process=False), role)
            for p, role in parts]


def fuse(parts: list[Part], name: str = "the CAD model") -> trimesh.Trimesh:
    """The boolean union (manifold3d) of closed parts: one watertight solid. Refuses a part that
    is not a closed, outward-facing solid, since the union would silently drop or invert it."""
    # imported here: manifold3d is the data extra's, and the CLI imports this module for its help
    from manifold3d import Manifold, ManifoldError, Mesh, OpType

    solids = []
    for k, (mesh, role) in enumerate(parts):
        try:
            solid = Manifold(Mesh(vert_properties=np.asarray(mesh.vertices, np.float32),
                                  tri_verts=np.asarray(mesh.faces, np.uint32)))
        except ManifoldError as e:
            raise RuntimeError(f"{name}: part {k} ({role}) is not a closed mesh: {e}") from None
        if not solid.volume() > 0:
            raise RuntimeError(f"{name}: part {k} ({role}) encloses no volume ({solid.volume():.3g}): flat or inside out")
        solids.append(solid)
    out = Manifold.batch_boolean(solids, OpType.Add).to_mesh()
    fused = trimesh.Trimesh(out.vert_properties, out.tri_verts, process=False)
    if not fused.is_watertight:
        raise RuntimeError(f"{name}: the fused CAD mesh is not watertight")
    return fused


def build_instance(category: str, subtype: str, instance: int, seed: int) -> tuple[trimesh.Trimesh, list[Part]]:
    """Instance ``instance`` (0-based) of a subtype: (fused watertight mesh, normalised parts).
    The same arguments give the same mesh, whatever the layout."""
    names = [s.name for s in SUBTYPES[category]]
    if subtype not in names:
        raise ValueError(f"subtype: category {category!r} has {names}, got {subtype!r}")
    t = names.index(subtype)
    shipped = SHIPPED.get(category)
    if shipped is not None and t == 0 and instance == 0:
        raw = shipped()
    else:
        raw = SUBTYPES[category][t].build(np.random.default_rng([seed, CATEGORIES.index(category), t, instance]))
    parts = normalise(raw)
    return fuse(parts, f"{category} {subtype} #{instance}"), parts


def build_cad_model(category: str, cad_index: int, seed: int, layout: CadLayout | None = None) -> CadModel:
    """CAD model ``cad_index`` (1-based) of ``category`` under ``layout`` (default :class:`CadLayout`)."""
    if category not in SUBTYPES:
        raise ValueError(f"category: expected one of {list(CATEGORIES)}, got {category!r}")
    entries = (layout or CadLayout()).entries(category)
    if not 1 <= cad_index <= len(entries):
        raise ValueError(f"cad_index: expected 1..{len(entries)} (1-based as PASCAL3D+) for {category!r}, "
                         f"got {cad_index}")
    e = entries[cad_index - 1]
    mesh, parts = build_instance(category, e.subtype, e.instance, seed)
    return CadModel(category, cad_index, mesh, parts, e.subtype)

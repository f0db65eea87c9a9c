"""The held-out world family (``"heldout"``): built differently from the town, for evaluation only.

**Never train or tune on it.** LocNet weights, thresholds, MCL and verification gates are chosen on the town
family (``slam.sim.world.World``, the training family); this family exists to show that they hold in worlds
they never saw. It shares the town's machinery through ``StreetWorld`` (tiles, caching, raycasting, placement
along the streets, clearance checks, session changes, primitives); what it builds differs:

- Layout: an 80 m neighbourhood field on a grid turned by 30 degrees picks one of three street-side models.
  ``terrace``: continuous facades of 10 m row houses flush behind the pavement, 1-5 storeys, gable roofs
  with the ridge along the street or flat roofs with a parapet, so the skyline steps from house to house;
  avenue trees with tall narrow crowns in the pavement; bollards at the kerb; dense parking.
  ``detached``: houses behind 5-9 m front yards, turned a little, with gable or hip roofs (a hip roof on a
  squarish house is a pyramid); hedges along the front, bushes and conifers in the yards.
  ``industrial``: sheds 20-45 m long with shallow roofs behind deep forecourts, stacked shipping containers,
  open post-and-rail fences, guard rails at the road edge, parked vans.
- Street furniture on 4 m cells: lamp posts with an arm over the kerb, bus shelters with a stop sign.
- Ground: a crowned road (2.5 % cross-fall), a 15 cm kerb, a 2.5 m pavement, then verges that rise (cuttings)
  or fall (embankments) away from the road by up to 10 % over 30 m, set by a smooth field; guard rails line
  the steep embankments.
- Statistics: other cell sizes (10 m lots, 25 m yards, 4 m kerb cells), narrower roads (half width 4.6-6 m),
  lower buildings than the town, more and smaller vegetation.

Labels: the town's set. Houses, sheds and containers are ``building``; fences, guard rails and bus shelters
``wall``; lamps, bollards and sign posts ``pole``; stop signs ``sign``; trees, hedges and bushes ``tree``.
Session changes are the town's (``StreetWorld``): parked vehicles gone or moved, new objects, vegetation
(every ``tree`` object) x 0.75-1.25, dynamic agents; everything else is identical in every session.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull

from slam.sim.world import Obj, StreetWorld, _car, merge, prism, rectangle, scaled

LOT_CELL = 10.0  # m; one house / hedge / yard / fence candidate per cell (a terrace's house frontage)
YARD_CELL = 25.0  # m; one shed / container stack candidate per cell
KERB_CELL = 4.0  # m; street furniture, avenue trees, parked vehicles
NEIGHBOURHOOD_CELL = 80.0
NEIGHBOURHOOD_TURN = np.radians(30.0)
KINDS = ("terrace", "detached", "industrial")
HALF_WIDTH, HALF_WIDTH_SWING = 5.3, 0.7  # m; the road's half width varies within 4.6-6.0 m
KERB = 0.15
CAMBER = 0.025  # road cross-fall from the crown to the kerb
PAVEMENT = 2.5  # m of paving behind the kerb before the verge starts
VERGE_RUN = 30.0  # m over which a verge keeps rising or falling
_NAMES = ("neighbourhood", "bank", "house", "hedge", "yard", "fence", "shed", "container", "tree", "bollard", "lamp",
          "shelter", "rail", "car", "new", "car_change", "tree_change", "dynamic")  # fmt: skip
_CODES = {name: 101 + i for i, name in enumerate(_NAMES)}  # apart from the town's codes: no shared draws


def pitched(footprint: np.ndarray, base: float, eave: float, ridge: float, hip: float) -> tuple[np.ndarray, np.ndarray]:
    """A house on a ``rectangle`` footprint: walls up to ``eave``, a roof up to a ridge at ``ridge`` along the
    footprint's length, the ridge shortened at both ends by the fraction ``hip`` (0: gable ends)."""
    start, end = footprint[[0, 3]].mean(axis=0), footprint[[1, 2]].mean(axis=0)
    inset = hip * (end - start) / 2
    ridge_line = np.array([start + inset, end - inset])
    points = np.vstack(
        [_at(footprint, base), _at(footprint, eave), _at(ridge_line, ridge)]
    )  # a convex solid: its hull is the walls, roof planes and gables
    return points, ConvexHull(points).simplices.astype(np.int32)


def _at(xy: np.ndarray, z: float) -> np.ndarray:
    return np.column_stack([xy, np.full(len(xy), z)])


def _van(center: np.ndarray, heading: float, length: float, width: float, ground: float):
    """A van or small truck: a cargo box and a lower cab in front."""
    ground, forward = float(ground), np.array([np.cos(heading), np.sin(heading)])
    height = 0.35 * length
    box = prism(
        rectangle(center - forward * length * 0.125, heading, length * 0.75, width), ground + 0.3, ground + height
    )
    cab = prism(rectangle(center + forward * length * 0.375, heading, length * 0.25, width * 0.95), ground + 0.3,
                ground + 0.8 * height)  # fmt: skip
    return merge([box, cab])


class HeldoutWorld(StreetWorld):
    """The held-out family (``"heldout"``): terraces, detached houses with yards and industrial lots; see the module."""

    family = "heldout"
    codes = _CODES

    def __init__(self, *args, **kwargs):
        self._neighbourhoods: dict[tuple[int, int], dict] = {}
        super().__init__(*args, **kwargs)

    def layers(self):
        return ((YARD_CELL, self._yard_cell), (LOT_CELL, self._lot_cell), (KERB_CELL, self._kerb_cell))

    # -- fields over the plane
    def road_half_width(self, xy: np.ndarray) -> np.ndarray:
        xy = self._wrap(xy)
        phase = (self.seed % 991) * 0.53
        swing = np.sin(xy[..., 0] / 131.0 + phase) * np.sin(xy[..., 1] / 173.0 + 2.0 * phase)
        return HALF_WIDTH + HALF_WIDTH_SWING * swing

    def bank(self, xy: np.ndarray) -> np.ndarray:
        """Slope of the verges away from the road (rise per metre, -0.1..0.1): cuttings > 0, embankments < 0."""
        xy = self._wrap(xy)
        phase = (self.seed % 983) * 0.71
        return 0.1 * np.sin(xy[..., 0] / 211.0 - phase) * np.cos(xy[..., 1] / 157.0 + phase)

    def ground_height(self, xy: np.ndarray) -> np.ndarray:
        """The road's height (``road_level``) with a crowned cross-section, the kerb, then sloping verges."""
        road, distance = self.road_level(xy)
        edge = self.road_half_width(xy)
        verge = np.clip(distance - edge - PAVEMENT, 0.0, VERGE_RUN) * self.bank(xy)
        return road - CAMBER * np.minimum(distance, edge) + KERB * (distance > edge) + verge

    def ground_reflectance(self, distance: np.ndarray, edge: np.ndarray) -> np.ndarray:
        # dark asphalt, paving, then grass
        return np.where(distance < edge, 0.07, np.where(distance < edge + PAVEMENT, 0.35, 0.6))

    def neighbourhood(self, xy: np.ndarray) -> dict:
        """The street-side model and its statistics at ``xy`` (cells of a grid turned by 30 degrees)."""
        c, s = np.cos(NEIGHBOURHOOD_TURN), np.sin(NEIGHBOURHOOD_TURN)
        cell = tuple(np.floor(self._wrap(xy) @ np.array([[c, -s], [s, c]]) / NEIGHBOURHOOD_CELL).astype(int))
        if cell not in self._neighbourhoods:
            rng = self._rng("neighbourhood", *cell, NEIGHBOURHOOD_CELL)
            kind = KINDS[rng.choice(3, p=[0.4, 0.35, 0.25])]
            self._neighbourhoods[cell] = {
                "kind": kind,
                "storeys": int(rng.integers(2, 4)),
                "flat_roofs": rng.uniform(0.05, 0.4),
                "setback": rng.uniform(0.0, 1.5),
                "houses": rng.uniform(0.55, 0.95),
                "hedges": rng.uniform(0.3, 0.9),
                "bushes": rng.uniform(0.3, 0.8),
                "avenue": rng.choice([0.0, rng.uniform(0.4, 0.7)], p=[0.4, 0.6]),
                "bollards": rng.uniform(0.0, 0.5),
                "lamps": rng.uniform(0.1, 0.25),
                "parking": {
                    "terrace": rng.uniform(0.4, 0.75),
                    "detached": rng.uniform(0.05, 0.3),
                    "industrial": rng.uniform(0.1, 0.4),
                }[kind],
                "sheds": rng.uniform(0.5, 0.9),
                "containers": rng.uniform(0.1, 0.5),
                "fences": rng.uniform(0.4, 0.9),
                "rails": rng.uniform(0.3, 0.8),
            }
        return self._neighbourhoods[cell]

    # -- objects
    def _base(self, footprint: np.ndarray) -> float:
        """Foundation level of a footprint on sloping ground: below its lowest corner."""
        return float(self.ground_height(footprint).min()) - 0.5

    def _lot_cell(self, ix: int, iy: int) -> list[Obj]:
        centre = (np.array([ix, iy]) + 0.5) * LOT_CELL
        hood = self.neighbourhood(centre)
        if hood["kind"] == "terrace":
            return self._row_house(ix, iy, hood, centre)
        if hood["kind"] == "detached":
            return self._detached_lot(ix, iy, hood)
        return self._fence(ix, iy, hood)

    def _row_house(self, ix: int, iy: int, hood: dict, centre: np.ndarray) -> list[Obj]:
        """A terrace house at the cell's centre, not at a random spot: one house every 10 m of street with the
        frontages overlapping a little, so the facade is continuous but for a few alleys."""
        rng = self._rng("house", ix, iy, LOT_CELL)
        storeys, depth, alley, flat, rise, reflectance = (
            max(1, hood["storeys"] + int(rng.integers(-1, 2))), rng.uniform(9.0, 13.0), rng.random() < 0.08,
            rng.random() < hood["flat_roofs"], rng.uniform(2.5, 4.5), rng.uniform(0.15, 0.45))  # fmt: skip
        setback = PAVEMENT + hood["setback"]
        place = self._placement(rng, ix, iy, LOT_CELL, (setback, setback), spot=centre)
        if place is None or alley:
            return []
        center, heading, outward = place
        footprint = rectangle(center + outward * depth / 2, heading, LOT_CELL * 1.15, depth)
        if not self._outline_clear_of_streets(footprint, 2.0):
            return []
        base = self._base(footprint)
        eave = base + 1.1 + 3.0 * storeys
        mesh = prism(footprint, base, eave + 0.8) if flat else pitched(footprint, base, eave, eave + rise, 0.0)
        return [Obj("building", ("house", ix, iy), *mesh, reflectance)]

    def _detached_lot(self, ix: int, iy: int, hood: dict) -> list[Obj]:
        """A house behind its front yard, a hedge along the front, bushes and a conifer in the yard."""
        out = []
        rng = self._rng("house", ix, iy, LOT_CELL)
        u, frontage, depth, storeys, hip, across, rise, turn, yard, reflectance = (
            rng.random(), rng.uniform(8.0, 12.0), rng.uniform(7.0, 10.0), int(rng.integers(1, 3)), rng.random() < 0.5,
            rng.random() < 0.4, rng.uniform(2.0, 3.5), rng.uniform(-0.15, 0.15), rng.uniform(5.0, 9.0),
            rng.uniform(0.2, 0.6))  # fmt: skip
        place = self._placement(rng, ix, iy, LOT_CELL, (PAVEMENT + yard, PAVEMENT + yard))
        if place is not None and u < hood["houses"]:
            center, heading, outward = place
            center = center + outward * depth / 2
            # ridge along the street, or across it (the footprint turned by 90 degrees)
            footprint = (rectangle(center, heading + turn + np.pi / 2, depth, frontage) if across
                         else rectangle(center, heading + turn, frontage, depth))  # fmt: skip
            length, width = (depth, frontage) if across else (frontage, depth)
            if self._outline_clear_of_streets(footprint, 4.0):
                base = self._base(footprint)
                eave = base + 0.8 + 2.8 * storeys
                mesh = pitched(footprint, base, eave, eave + rise, min(width / length, 0.9) if hip else 0.0)
                out.append(Obj("building", ("house", ix, iy), *mesh, reflectance))
        grow = self.vegetation_scale(ix, iy, LOT_CELL)
        rng = self._rng("hedge", ix, iy, LOT_CELL)
        u, length, width, height = rng.random(), rng.uniform(6.0, 9.5), rng.uniform(0.6, 1.0), rng.uniform(0.9, 1.8)
        place = self._placement(rng, ix, iy, LOT_CELL, (PAVEMENT + 0.2, PAVEMENT + 0.6))
        if place is not None and u < hood["hedges"]:
            center, heading, outward = place
            footprint = rectangle(center + outward * width / 2, heading, length, width)
            if self._outline_clear_of_streets(footprint, PAVEMENT):
                base = float(self.ground_height(center))
                out.append(Obj("tree", ("hedge", ix, iy), *prism(footprint, base - 0.2, base + height * grow), 0.5))
        rng = self._rng("yard", ix, iy, LOT_CELL)
        parts = []
        for _ in range(3):
            place = self._placement(rng, ix, iy, LOT_CELL, (PAVEMENT + 1.5, PAVEMENT + 6.0))
            u, radius = rng.random(), rng.uniform(0.5, 1.3) * grow
            if place is not None and u < hood["bushes"] and self._clear_of_streets(place[0][None], PAVEMENT):
                base = float(self.ground_height(place[0]))
                parts.append(
                    scaled("sphere", np.array([*place[0], base + 0.5 * radius]), radius * np.array([1, 1, 0.8]))
                )
        place = self._placement(rng, ix, iy, LOT_CELL, (PAVEMENT + 2.0, PAVEMENT + 8.0))
        u, trunk, radius, height = rng.random(), rng.uniform(0.8, 1.5), rng.uniform(1.0, 2.0), rng.uniform(4.0, 9.0)
        if place is not None and u < 0.35 and self._clear_of_streets(place[0][None], PAVEMENT):
            base = float(self.ground_height(place[0]))
            parts.append(scaled("cylinder", np.array([*place[0], base - 0.1]), np.array([0.18, 0.18, trunk + 0.4])))
            parts.append(scaled("cone", np.array([*place[0], base + trunk]), np.array([radius, radius, height]) * grow))
        if parts:
            out.append(Obj("tree", ("yard", ix, iy), *merge(parts), 0.5))
        return out

    def _fence(self, ix: int, iy: int, hood: dict) -> list[Obj]:
        """An open post-and-rail fence along an industrial lot's front: the scanner sees through it."""
        rng = self._rng("fence", ix, iy, LOT_CELL)
        u, height, reflectance = rng.random(), rng.uniform(1.6, 2.2), rng.uniform(0.3, 0.6)
        place = self._placement(rng, ix, iy, LOT_CELL, (PAVEMENT + 0.3, PAVEMENT + 0.5))
        if place is None or u > hood["fences"]:
            return []
        center, heading, _ = place
        if not self._outline_clear_of_streets(rectangle(center, heading, LOT_CELL + 0.4, 0.1), 1.5):
            return []
        base, forward = float(self.ground_height(center)), np.array([np.cos(heading), np.sin(heading)])
        posts = [prism(rectangle(center + forward * t, heading, 0.1, 0.1), base - 0.2, base + height)
                 for t in np.arange(-5.0, 5.01, 2.5)]  # fmt: skip
        rails = [prism(rectangle(center, heading, LOT_CELL + 0.4, 0.06), base + z, base + z + 0.08)
                 for z in (0.25, height / 2, height - 0.1)]  # fmt: skip
        return [Obj("wall", ("fence", ix, iy), *merge(posts + rails), reflectance)]

    def _yard_cell(self, ix: int, iy: int) -> list[Obj]:
        """An industrial lot: a shed behind its forecourt, a stack of shipping containers."""
        hood = self.neighbourhood((np.array([ix, iy]) + 0.5) * YARD_CELL)
        if hood["kind"] != "industrial":
            return []
        out = []
        rng = self._rng("shed", ix, iy, YARD_CELL)
        u, length, depth, height, flat, rise, setback, reflectance = (
            rng.random(), rng.uniform(20.0, 45.0), rng.uniform(14.0, 28.0), rng.uniform(5.0, 10.0), rng.random() < 0.4,
            rng.uniform(0.6, 1.5), rng.uniform(6.0, 14.0), rng.uniform(0.3, 0.7))  # fmt: skip
        place = self._placement(rng, ix, iy, YARD_CELL, (PAVEMENT + setback, PAVEMENT + setback))
        if place is not None and u < hood["sheds"]:
            center, heading, outward = place
            footprint = rectangle(center + outward * depth / 2, heading, length, depth)
            if self._outline_clear_of_streets(footprint, 5.0):
                base = self._base(footprint)
                eave = base + height
                mesh = prism(footprint, base, eave) if flat else pitched(footprint, base, eave, eave + rise, 0.0)
                out.append(Obj("building", ("shed", ix, iy), *mesh, reflectance))
        # containers of 6.1 or 12.2 m, stacked one to three high, each a little off the one below
        rng = self._rng("container", ix, iy, YARD_CELL)
        u, levels, length, reflectance = (
            rng.random(),
            int(rng.integers(1, 4)),
            rng.choice([6.06, 12.19]),
            rng.uniform(0.2, 0.7),
        )
        place = self._placement(rng, ix, iy, YARD_CELL, (PAVEMENT + 1.5, PAVEMENT + 4.0))
        shifts, turns = rng.uniform(-0.3, 0.3, (levels, 2)), rng.uniform(-0.05, 0.05, levels)
        if place is not None and u < hood["containers"]:
            center, heading, outward = place
            center = center + outward * 1.22
            boxes = [rectangle(center + shift, heading + turn, length, 2.44) for shift, turn in zip(shifts, turns)]
            if all(self._outline_clear_of_streets(box, 2.0) for box in boxes):
                base = self._base(boxes[0]) + 0.5
                mesh = merge([prism(box, base + 2.59 * k, base + 2.59 * (k + 1)) for k, box in enumerate(boxes)])
                out.append(Obj("building", ("container", ix, iy), *mesh, reflectance))
        return out

    def _kerb_cell(self, ix: int, iy: int) -> list[Obj]:
        centre = (np.array([ix, iy]) + 0.5) * KERB_CELL
        if self.street_distance(centre)[0] > HALF_WIDTH + HALF_WIDTH_SWING + 2.0 + 2 * KERB_CELL:
            return []  # no band of this cell (all within 2 m of the road edge) reaches a street
        hood = self.neighbourhood(centre)
        out = self._avenue_tree(ix, iy, hood, centre) + self._bollard(ix, iy, hood) + self._lamp(ix, iy, hood)
        out += self._bus_stop(ix, iy, hood) + self._guard_rail(ix, iy, hood) + self._parked(ix, iy, hood)
        if self.session > 0:
            out += self.new_objects(ix, iy, KERB_CELL)
        return out

    def _avenue_tree(self, ix: int, iy: int, hood: dict, centre: np.ndarray) -> list[Obj]:
        """Trees in the pavement of terraces, tall narrow crowns; at cell centres, so they stand in rows."""
        rng = self._rng("tree", ix, iy, KERB_CELL)
        u, trunk, radius, half_height = rng.random(), rng.uniform(1.5, 2.5), rng.uniform(0.8, 1.4), rng.uniform(2.5, 4)
        place = self._placement(rng, ix, iy, KERB_CELL, (1.3, 1.5), spot=centre)
        if hood["kind"] != "terrace" or place is None or u > hood["avenue"]:
            return []
        center = place[0]
        if not self._clear_of_streets(center[None], 0.8):
            return []
        grow, base = self.vegetation_scale(ix, iy, KERB_CELL), float(self.ground_height(center))
        stem = scaled("cylinder", np.array([*center, base - 0.1]), np.array([0.15, 0.15, trunk + 0.5]))
        crown = scaled("sphere", np.array([*center, base + trunk + half_height * grow]),
                       np.array([radius, radius, half_height]) * grow)  # fmt: skip
        return [Obj("tree", ("tree", ix, iy), *merge([stem, crown]), 0.55)]

    def _bollard(self, ix: int, iy: int, hood: dict) -> list[Obj]:
        """Bollards at the kerb of terraces."""
        rng = self._rng("bollard", ix, iy, KERB_CELL)
        u, height, radius = rng.random(), rng.uniform(0.9, 1.1), rng.uniform(0.08, 0.12)
        place = self._placement(rng, ix, iy, KERB_CELL, (0.35, 0.45))
        if hood["kind"] != "terrace" or place is None or u > hood["bollards"]:
            return []
        center = place[0]
        if not self._clear_of_streets(center[None], 0.2):
            return []
        base = float(self.ground_height(center))
        bollard = scaled("cylinder", np.array([*center, base - 0.1]), np.array([radius, radius, height + 0.1]))
        return [Obj("pole", ("bollard", ix, iy), *bollard, 0.6)]

    def _lamp(self, ix: int, iy: int, hood: dict) -> list[Obj]:
        """A lamp post with an arm reaching over the kerb: high above the parking lane, clear of the lanes."""
        rng = self._rng("lamp", ix, iy, KERB_CELL)
        u, height, radius, arm = rng.random(), rng.uniform(6.0, 9.0), rng.uniform(0.08, 0.12), rng.uniform(1.2, 1.8)
        place = self._placement(rng, ix, iy, KERB_CELL, (0.6, 0.8))
        if place is None or u > hood["lamps"]:
            return []
        center, heading, outward = place
        reach = rectangle(center - outward * arm / 2, heading + np.pi / 2, arm, 0.1)
        if not (self._clear_of_streets(center[None], 0.3) and self._clear_of_streets(reach, -1.5)):
            return []
        base = float(self.ground_height(center))
        post = scaled("cylinder", np.array([*center, base - 0.1]), np.array([radius, radius, height]))
        head = prism(rectangle(center - outward * arm, heading, 0.5, 0.25), base + height - 0.3, base + height)
        mesh = merge([post, prism(reach, base + height - 0.15, base + height), head])
        return [Obj("pole", ("lamp", ix, iy), *mesh, 0.45)]

    def _bus_stop(self, ix: int, iy: int, hood: dict) -> list[Obj]:
        """A bus shelter (back and side panels, a roof) and a stop sign on a post, in residential streets."""
        rng = self._rng("shelter", ix, iy, KERB_CELL)
        u, length, reflectance = rng.random(), rng.uniform(3.0, 4.5), rng.uniform(0.3, 0.6)
        place = self._placement(rng, ix, iy, KERB_CELL, (1.1, 1.2))
        if hood["kind"] == "industrial" or place is None or u > 0.02:
            return []
        center, heading, outward = place
        forward = np.array([np.cos(heading), np.sin(heading)])
        roof = rectangle(center + outward * 0.65, heading, length + 0.2, 1.5)
        if not self._outline_clear_of_streets(roof, 0.3):
            return []
        panels = [rectangle(center + outward * 1.3, heading, length, 0.06)] + [
            rectangle(center + outward * 0.65 + forward * side * length / 2, heading + np.pi / 2, 1.3, 0.06)
            for side in (-1, 1)
        ]
        base = float(self.ground_height(center + outward))
        shelter = merge(
            [prism(panel, base + 0.1, base + 2.3) for panel in panels] + [prism(roof, base + 2.3, base + 2.4)]
        )
        stop = center + forward * (length / 2 + 1.0)
        post = scaled("cylinder", np.array([*stop, base - 0.1]), np.array([0.05, 0.05, 2.8]))
        plate = prism(rectangle(stop - outward * 0.08, heading, 0.5, 0.04), base + 2.2, base + 2.7)
        return [Obj("wall", ("shelter", ix, iy), *shelter, reflectance), Obj("pole", ("stop_post", ix, iy), *post, 0.4),
                Obj("sign", ("stop_sign", ix, iy), *plate, 0.95)]  # fmt: skip

    def _guard_rail(self, ix: int, iy: int, hood: dict) -> list[Obj]:
        """Guard rails along industrial roads and wherever the verge falls away steeply."""
        rng = self._rng("rail", ix, iy, KERB_CELL)
        u, reflectance = rng.random(), rng.uniform(0.5, 0.8)
        place = self._placement(rng, ix, iy, KERB_CELL, (0.4, 0.5))
        if place is None or not ((hood["kind"] == "industrial" and u < hood["rails"]) or self.bank(place[0]) < -0.06):
            return []
        center, heading, _ = place
        beam = rectangle(center, heading, KERB_CELL + 0.4, 0.08)  # overlapping the next cell's: a continuous rail
        if not self._outline_clear_of_streets(beam, 0.2):
            return []
        base, forward = float(self.ground_height(center)), np.array([np.cos(heading), np.sin(heading)])
        posts = [prism(rectangle(center + forward * t, heading, 0.1, 0.1), base - 0.2, base + 0.75) for t in (-1, 1)]
        return [Obj("wall", ("rail", ix, iy), *merge([*posts, prism(beam, base + 0.45, base + 0.75)]), reflectance)]

    def _parked(self, ix: int, iy: int, hood: dict) -> list[Obj]:
        """Parked cars, and vans in industrial streets (nearer the kerb: they are wider)."""
        rng = self._rng("car", ix, iy, KERB_CELL)
        u, van, reflectance = rng.random(), hood["kind"] == "industrial" and rng.random() < 0.6, rng.uniform(0.2, 0.8)
        if van:
            length, width, band, shape = rng.uniform(5.5, 7.0), rng.uniform(1.9, 2.1), (-1.1, -1.05), _van
        else:
            length, width, band, shape = rng.uniform(3.8, 4.8), rng.uniform(1.65, 1.85), (-1.3, -1.0), _car
        place = self._placement(rng, ix, iy, KERB_CELL, band)
        if place is None or u > hood["parking"]:
            return []
        center, heading, _ = place
        return self.parked_vehicle(ix, iy, KERB_CELL, center, heading, length, width, reflectance, shape)

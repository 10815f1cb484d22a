"""Procedural 2.5D city layout: roads, lots, buildings, trees, parking, car slots.

Everything is placed on the heightfield cell grid (integer cell rectangles
``(r0, c0, r1, c1)``, end-exclusive, row 0 = north edge) so that walls fall exactly
on cell boundaries. The layout holds geometry only; :mod:`surface` rasterises it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Rect = tuple[int, int, int, int]


@dataclass(frozen=True)
class Building:
    id: int                     # >= 1, index into the facade material table
    rect: Rect                  # bounding rectangle of the footprint
    notch: Rect | None          # rectangle removed from one corner (L-shape) or None
    base: float                 # local height of the ground floor (top of terrain under it)
    height: float               # wall height above base at the eaves (4..60 m)
    roof: str                   # "flat" or "gable"
    ridge_along_rows: bool      # gable ridge runs north-south (along rows) if True
    pitch_deg: float            # gable roof slope
    parapet: float              # parapet height on flat roofs (0 = none)

    @property
    def top(self) -> float:
        """Height of the outer wall top at the footprint corners."""
        return self.base + self.height + (self.parapet if self.roof == "flat" else 0.0)

    def corner_cells(self) -> list[tuple[int, int]]:
        """Footprint outline vertices as (row, col) grid corners (cell boundary indices)."""
        r0, c0, r1, c1 = self.rect
        if self.notch is None:
            return [(r0, c0), (r0, c1), (r1, c1), (r1, c0)]
        nr0, nc0, nr1, nc1 = self.notch
        pts = {(r0, c0), (r0, c1), (r1, c1), (r1, c0)}
        corner = (nr0 if nr0 != r0 else nr1, nc0 if nc0 != c0 else nc1)  # inner corner
        outer = (r0 if nr0 == r0 else r1, c0 if nc0 == c0 else c1)       # removed corner
        pts.discard(outer)
        pts |= {corner, (outer[0], corner[1]), (corner[0], outer[1])}
        return sorted(pts)


@dataclass(frozen=True)
class RoofDetail:
    building: int
    rect: Rect
    height: float               # above the roof surface
    kind: str                   # "vent", "hvac", "skylight"


@dataclass(frozen=True)
class Tree:
    row: float                  # canopy centre in cell units
    col: float
    radius: float               # canopy radius in cells
    trunk: float                # canopy bottom above ground (m)
    crown: float                # canopy thickness (m)
    tone: float                 # colour variation in [0, 1]


@dataclass(frozen=True)
class CarSlot:
    rect: Rect                  # footprint in cells
    along_rows: bool            # car length runs north-south


@dataclass(frozen=True)
class Car:
    slot: CarSlot
    colour: tuple[float, float, float]
    height: float


@dataclass(frozen=True)
class Road:
    along_rows: bool            # runs north-south
    lo: int                     # carriageway extent across the road (cells)
    hi: int
    sidewalk: int               # sidewalk width (cells) on each side


@dataclass(frozen=True)
class Hedge:
    rect: Rect                  # footprint in cells (a strip along a lot edge)
    height: float               # above the ground (m)


@dataclass(frozen=True)
class SportsField:
    rect: Rect                  # the pitch inside its markings, on levelled ground
    along_rows: bool            # long axis runs north-south
    track: bool                 # a running track around the pitch


@dataclass(frozen=True)
class CityLayout:
    shape: tuple[int, int]      # heightfield grid (rows, cols)
    cell: float                 # metres per cell
    roads: tuple[Road, ...]
    lots: tuple[tuple[Rect, str], ...]       # (rect, kind): building | parking | park (city);
                                             # house | sports | green (a park) | lawn | parking (suburb)
    buildings: tuple[Building, ...]
    roof_details: tuple[RoofDetail, ...]
    trees: tuple[Tree, ...]
    car_slots: tuple[CarSlot, ...]
    terrain: np.ndarray         # (rows, cols) float32 ground height, local metres
    hedges: tuple[Hedge, ...] = ()
    fields: tuple[SportsField, ...] = ()


def generate_layout(rng: np.random.Generator, cell: float, terrain: np.ndarray,
                    max_height_m: float = 60.0) -> CityLayout:
    """Lay out a city over the square ``terrain`` grid of ``cell``-metre cells."""
    n = terrain.shape[0]
    m = lambda metres: max(1, int(round(metres / cell)))  # noqa: E731  metres -> cells
    roads_ns = _road_lines(rng, n, m)
    roads_ew = _road_lines(rng, n, m)
    roads, blocks = road_grid(roads_ns, roads_ew, n, m(8))
    centre = n / 2.0
    lots: list[tuple[Rect, str]] = []
    buildings: list[Building] = []
    details: list[RoofDetail] = []
    trees: list[Tree] = []
    slots: list[CarSlot] = []
    for block in blocks:
        for lot in split(rng, block, m(30), m(70)):
            r0, c0, r1, c1 = lot
            dist_m = np.hypot((r0 + r1) / 2 - centre, (c0 + c1) / 2 - centre) * cell
            downtown = float(np.exp(-(dist_m / 220.0) ** 2))  # taller and denser towards the centre
            u = rng.random()
            kind = "building" if u < 0.62 + 0.18 * downtown else ("parking" if u < 0.82 + 0.08 * downtown else "park")
            lots.append((lot, kind))
            if kind == "building":
                b = _building(rng, len(buildings) + 1, lot, terrain, downtown, m, max_height_m)
                if b is None:
                    lots[-1] = (lot, "park")
                    trees += scatter_trees(rng, lot, m, density=0.004)
                    continue
                buildings.append(b)
                details += _roof_details(rng, b, m)
                trees += yard_trees(rng, lot, b, m)
            elif kind == "parking":
                slots += parking_slots(rng, lot, m)
                trees += edge_trees(rng, lot, m)
            else:
                trees += scatter_trees(rng, lot, m, density=0.012)
    trees += street_trees(rng, roads, n, m)
    slots += road_slots(rng, roads, n, m)
    return CityLayout(shape=(n, n), cell=cell, roads=roads, lots=tuple(lots), buildings=tuple(buildings),
                      roof_details=tuple(details), trees=tuple(trees), car_slots=tuple(slots),
                      terrain=terrain)


def draw_cars(rng: np.random.Generator, slots: tuple[CarSlot, ...], occupancy: float) -> tuple[Car, ...]:
    """Occupy a random subset of the slots with cars of varied colours."""
    palette = np.array([[0.9, 0.9, 0.92], [0.1, 0.1, 0.12], [0.55, 0.56, 0.6], [0.7, 0.1, 0.1],
                        [0.1, 0.2, 0.5], [0.75, 0.75, 0.78], [0.2, 0.35, 0.25], [0.85, 0.75, 0.3],
                        [0.35, 0.22, 0.15], [0.95, 0.95, 0.95]])
    cars = []
    for slot in slots:
        if rng.random() < occupancy:
            c = palette[rng.integers(len(palette))] * rng.uniform(0.85, 1.1)
            cars.append(Car(slot, tuple(float(v) for v in np.clip(c, 0, 1)), float(rng.uniform(1.4, 1.9))))
    return tuple(cars)


def road_grid(roads_ns, roads_ew, n: int, min_cells: int) -> tuple[tuple[Road, ...], list[Rect]]:
    """Roads from (lo, hi, sidewalk) lines, and the blocks between them (inside the
    sidewalks) larger than ``min_cells`` both ways."""
    roads = tuple(Road(True, lo, hi, sw) for lo, hi, sw in roads_ns) + tuple(
        Road(False, lo, hi, sw) for lo, hi, sw in roads_ew)
    col_cuts = [(0, 0, 0)] + roads_ns + [(n, n, 0)]
    row_cuts = [(0, 0, 0)] + roads_ew + [(n, n, 0)]
    blocks: list[Rect] = []
    for (_, a_hi, a_sw), (b_lo, _, b_sw) in zip(row_cuts[:-1], row_cuts[1:]):
        for (_, c_hi, c_sw), (d_lo, _, d_sw) in zip(col_cuts[:-1], col_cuts[1:]):
            r0, r1 = a_hi + a_sw, b_lo - b_sw
            c0, c1 = c_hi + c_sw, d_lo - d_sw
            if r1 - r0 > min_cells and c1 - c0 > min_cells:
                blocks.append((r0, c0, r1, c1))
    return roads, blocks


def _road_lines(rng, n, m) -> list[tuple[int, int, int]]:
    lines = []
    pos = int(rng.uniform(m(25), m(70)))
    while True:
        width = m(rng.choice([7.0, 9.0, 12.0, 15.0]))
        sidewalk = m(rng.uniform(2.5, 4.5))
        if pos + width + sidewalk > n - m(20):
            break
        lines.append((pos, pos + width, sidewalk))
        pos += width + m(rng.uniform(70.0, 140.0))
    return lines


def split(rng, rect: Rect, min_cells: int, max_cells: int) -> list[Rect]:
    r0, c0, r1, c1 = rect
    h, w = r1 - r0, c1 - c0
    if max(h, w) <= max_cells or min(h, w) < 2 * min_cells and max(h, w) < 2 * min_cells:
        return [rect]
    if h >= w and h >= 2 * min_cells:
        cut = r0 + int(rng.uniform(min_cells, h - min_cells))
        return split(rng, (r0, c0, cut, c1), min_cells, max_cells) + split(rng, (cut, c0, r1, c1), min_cells, max_cells)
    if w >= 2 * min_cells:
        cut = c0 + int(rng.uniform(min_cells, w - min_cells))
        return split(rng, (r0, c0, r1, cut), min_cells, max_cells) + split(rng, (r0, cut, r1, c1), min_cells, max_cells)
    return [rect]


def _building(rng, bid, lot: Rect, terrain, downtown, m, max_height_m) -> Building | None:
    r0, c0, r1, c1 = lot
    sb = [m(rng.uniform(2.0, 6.0)) for _ in range(4)]
    rect = (r0 + sb[0], c0 + sb[1], r1 - sb[2], c1 - sb[3])
    h_cells, w_cells = rect[2] - rect[0], rect[3] - rect[1]
    if min(h_cells, w_cells) < m(7):
        return None
    notch = None
    if rng.random() < 0.35 and min(h_cells, w_cells) > m(14):
        nh = int(h_cells * rng.uniform(0.35, 0.6))
        nw = int(w_cells * rng.uniform(0.35, 0.6))
        top = rng.random() < 0.5
        left = rng.random() < 0.5
        nr = (rect[0], rect[0] + nh) if top else (rect[2] - nh, rect[2])
        nc = (rect[1], rect[1] + nw) if left else (rect[3] - nw, rect[3])
        notch = (nr[0], nc[0], nr[1], nc[1])
    # mostly low and mid-rise, a long tail of towers up to max_height_m
    height = float(np.clip(4.0 + rng.gamma(1.6, 2.0 + 10.0 * downtown), 4.0, max_height_m))
    gable = notch is None and height < 14.0 and rng.random() < 0.6
    base = float(terrain[rect[0]:rect[2], rect[1]:rect[3]].max())
    return Building(
        id=bid, rect=rect, notch=notch, base=base, height=height,
        roof="gable" if gable else "flat",
        ridge_along_rows=bool(h_cells >= w_cells),
        pitch_deg=float(rng.uniform(25.0, 40.0)),
        parapet=0.0 if gable or rng.random() < 0.25 else float(rng.uniform(0.6, 1.3)),
    )


def _roof_details(rng, b: Building, m) -> list[RoofDetail]:
    if b.roof != "flat":
        return []
    r0, c0, r1, c1 = b.rect
    inset = m(1.5)
    out = []
    area = (r1 - r0) * (c1 - c0) * (m(1) ** -2)
    count = int(rng.poisson(3 + area / 120.0))
    for _ in range(count):
        kind = rng.choice(["vent", "vent", "hvac", "skylight"])
        size = {"vent": (0.6, 1.4), "hvac": (2.0, 4.5), "skylight": (1.5, 4.0)}[kind]
        hh, ww = m(rng.uniform(*size)), m(rng.uniform(*size))
        if r1 - r0 - 2 * inset <= hh or c1 - c0 - 2 * inset <= ww:
            continue
        rr = int(rng.integers(r0 + inset, r1 - inset - hh))
        cc = int(rng.integers(c0 + inset, c1 - inset - ww))
        rect = (rr, cc, rr + hh, cc + ww)
        if b.notch is not None and _overlaps(rect, _grow(b.notch, inset)):
            continue
        height = {"vent": rng.uniform(0.5, 1.2), "hvac": rng.uniform(1.2, 2.2), "skylight": rng.uniform(0.2, 0.4)}[kind]
        out.append(RoofDetail(b.id, rect, float(height), str(kind)))
    return out


def make_tree(rng, row, col, m) -> Tree:
    return Tree(row=float(row), col=float(col), radius=float(rng.uniform(1.8, 5.0) * m(1)),
                trunk=float(rng.uniform(0.8, 2.5)), crown=float(rng.uniform(3.0, 9.0)), tone=float(rng.random()))


def scatter_trees(rng, lot: Rect, m, density: float) -> list[Tree]:
    r0, c0, r1, c1 = lot
    area_m2 = (r1 - r0) * (c1 - c0) / m(1) ** 2
    k = int(rng.poisson(density * area_m2))
    return [make_tree(rng, rng.uniform(r0 + m(3), max(r0 + m(3) + 1, r1 - m(3))),
                  rng.uniform(c0 + m(3), max(c0 + m(3) + 1, c1 - m(3))), m) for _ in range(k)]


def yard_trees(rng, lot: Rect, b: Building, m, density: float = 0.01, clearance: int = 1) -> list[Tree]:
    """Trees scattered over a lot, without those whose crown would touch the building
    (``clearance`` cells of air between them)."""
    out = []
    for t in scatter_trees(rng, lot, m, density=density):
        r0, c0, r1, c1 = b.rect
        pad = t.radius + clearance
        if not (r0 - pad < t.row < r1 + pad and c0 - pad < t.col < c1 + pad):
            out.append(t)
    return out


def edge_trees(rng, lot: Rect, m) -> list[Tree]:
    r0, c0, r1, c1 = lot
    out = []
    for c in np.arange(c0 + m(4), c1 - m(4), m(rng.uniform(7, 12))):
        if rng.random() < 0.7:
            out.append(make_tree(rng, r0 + m(2), c + m(rng.uniform(-1, 1)), m))
    return out


def street_trees(rng, roads, n, m) -> list[Tree]:
    out = []
    for road in roads:
        for side in (road.lo - road.sidewalk // 2, road.hi + road.sidewalk // 2):
            pos = m(rng.uniform(2, 10))
            while pos < n:
                if rng.random() < 0.4:
                    along, across = pos + m(rng.uniform(-1, 1)), side
                    out.append(make_tree(rng, along, across, m) if road.along_rows else make_tree(rng, across, along, m))
                pos += m(rng.uniform(8, 16))
    return out


def parking_slots(rng, lot: Rect, m) -> list[CarSlot]:
    r0, c0, r1, c1 = lot
    along_rows = (r1 - r0) < (c1 - c0)  # stalls face the short side
    slots = []
    stall_w, stall_l, aisle = m(2.6), m(5.2), m(6.5)
    car_w, car_l = m(1.8), m(4.5)
    if along_rows:
        row = r0 + m(2)
        while row + stall_l <= r1 - m(2):
            for c in range(c0 + m(2), c1 - m(2) - stall_w, stall_w):
                rr = row + (stall_l - car_l) // 2
                cc = c + (stall_w - car_w) // 2
                slots.append(CarSlot((rr, cc, rr + car_l, cc + car_w), True))
            row += stall_l + (aisle if (len(slots) // 2) % 2 == 0 else 0)
    else:
        col = c0 + m(2)
        while col + stall_l <= c1 - m(2):
            for r in range(r0 + m(2), r1 - m(2) - stall_w, stall_w):
                rr = r + (stall_w - car_w) // 2
                cc = col + (stall_l - car_l) // 2
                slots.append(CarSlot((rr, cc, rr + car_w, cc + car_l), False))
            col += stall_l + aisle
    return slots


def road_slots(rng, roads, n, m) -> list[CarSlot]:
    slots = []
    car_w, car_l = m(1.8), m(4.5)
    for road in roads:
        width = road.hi - road.lo
        lanes = [road.lo + width // 4, road.hi - width // 4]
        for lane in lanes:
            pos = int(rng.uniform(0, m(30)))
            while pos + car_l < n:
                a0, x0 = pos, lane - car_w // 2
                slots.append(CarSlot((a0, x0, a0 + car_l, x0 + car_w), True) if road.along_rows
                             else CarSlot((x0, a0, x0 + car_w, a0 + car_l), False))
                pos += car_l + m(rng.exponential(25.0)) + m(2)
    return slots


def _overlaps(a: Rect, b: Rect) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _grow(r: Rect, k: int) -> Rect:
    return (r[0] - k, r[1] - k, r[2] + k, r[3] + k)

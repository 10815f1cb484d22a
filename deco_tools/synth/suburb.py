"""Procedural suburban district: the open ground a dense city lacks and a depth
network trained on cities misreads (issue 13). Wide arterial roads with cars, blocks
of detached houses with gardens, hedges and driveways, sports fields with their
markings on levelled ground, parks and lawns with tree clusters and rows, and parking
lots. Same cell-grid conventions and layout type as :mod:`.city`."""

from __future__ import annotations

import numpy as np

from deco_tools.synth.city import (Building, CarSlot, CityLayout, Hedge, Rect, SportsField, Tree, edge_trees, make_tree,
                                   parking_slots, road_grid, road_slots, scatter_trees, split, street_trees,
                                   yard_trees)


TRACK_MARGIN_M = 22.0
"""A running track and its verge reach this far beyond the pitch's lines."""


def generate_suburb(rng: np.random.Generator, cell: float, terrain: np.ndarray) -> CityLayout:
    """Lay out a suburb over the square ``terrain`` grid of ``cell``-metre cells
    (the terrain under sports fields is levelled: the layout holds its own copy)."""
    n = terrain.shape[0]
    terrain = terrain.copy()
    m = lambda metres: max(1, int(round(metres / cell)))  # noqa: E731  metres -> cells
    roads_ns, roads_ew = _suburb_roads(rng, n, m), _suburb_roads(rng, n, m)
    roads, blocks = road_grid(roads_ns, roads_ew, n, m(20))
    lots: list[tuple[Rect, str]] = []
    buildings: list[Building] = []
    trees: list[Tree] = []
    slots: list[CarSlot] = []
    hedges: list[Hedge] = []
    fields: list[SportsField] = []
    order = rng.permutation(len(blocks))
    # Every suburb gets open ground: the two largest blocks that fit a pitch become
    # sports grounds, a few others parks and lawns; houses fill the rest.
    by_area = sorted(range(len(blocks)), key=lambda i: -(blocks[i][2] - blocks[i][0]) * (blocks[i][3] - blocks[i][1]))
    sports = set(by_area[:2])
    for i in order:
        block = blocks[i]
        if i in sports:
            field = _sports_field(rng, block, m)
            if field is not None:
                fields.append(field)
                lots.append((block, "sports"))
                _level(terrain, field.rect)
                trees += _tree_row(rng, block, m)
                slots += parking_slots(rng, _parking_strip(block, field, m), m)
                continue
        u = rng.random()
        if u < 0.12:
            lots.append((block, "green"))
            trees += _tree_clusters(rng, block, m)
            continue
        if u < 0.2:
            lots.append((block, "lawn"))
            trees += scatter_trees(rng, block, m, density=0.001)
            continue
        if u < 0.27:
            lots.append((block, "parking"))
            slots += parking_slots(rng, block, m)
            trees += edge_trees(rng, block, m)
            continue
        for lot in split(rng, block, m(16), m(34)):
            house = _house(rng, len(buildings) + 1, lot, terrain, m)
            if house is None:
                lots.append((lot, "lawn"))
                continue
            lots.append((lot, "house"))
            buildings.append(house)
            hedges += _hedges(rng, lot, m)
            trees += yard_trees(rng, lot, house, m, density=0.006, clearance=m(1))
    trees += street_trees(rng, roads, n, m)
    slots += road_slots(rng, roads, n, m)
    return CityLayout(shape=(n, n), cell=cell, roads=roads, lots=tuple(lots), buildings=tuple(buildings),
                      roof_details=(), trees=tuple(trees), car_slots=tuple(slots), terrain=terrain,
                      hedges=tuple(hedges), fields=tuple(fields))


def _suburb_roads(rng, n, m) -> list[tuple[int, int, int]]:
    """Residential streets with a wide arterial now and then; blocks of 90-160 m."""
    lines = []
    pos = int(rng.uniform(m(30), m(80)))
    while True:
        arterial = rng.random() < 0.3
        width = m(rng.choice([16.0, 20.0]) if arterial else rng.choice([6.5, 8.0]))
        sidewalk = m(rng.uniform(2.0, 3.5))
        if pos + width + sidewalk > n - m(25):
            break
        lines.append((pos, pos + width, sidewalk))
        pos += width + m(rng.uniform(90.0, 160.0))
    return lines


def _sports_field(rng, block: Rect, m) -> SportsField | None:
    """A football pitch (90-105 x 55-68 m) with a run-off, centred in the block."""
    r0, c0, r1, c1 = block
    h, w = r1 - r0, c1 - c0
    along_rows = h >= w
    length, width = m(rng.uniform(90.0, 105.0)), m(rng.uniform(55.0, 68.0))
    track = bool(rng.random() < 0.5)
    run_off = m(TRACK_MARGIN_M if track else 4.0)
    need_long, need_short = length + 2 * run_off, width + 2 * run_off
    if max(h, w) < need_long or min(h, w) < need_short:
        return None
    fh, fw = (length, width) if along_rows else (width, length)
    rr, cc = r0 + (h - fh) // 2, c0 + (w - fw) // 2
    return SportsField((rr, cc, rr + fh, cc + fw), along_rows, track)


def _parking_strip(block: Rect, field: SportsField, m) -> Rect:
    """The strip of the block beside the pitch's long side (a car park for visitors)."""
    r0, c0, r1, c1 = block
    g = m(TRACK_MARGIN_M) if field.track else 0
    fr0, fc0, fr1, fc1 = field.rect[0] - g, field.rect[1] - g, field.rect[2] + g, field.rect[3] + g
    if field.along_rows:
        return (r0, fc1 + m(6), r1, c1) if c1 - fc1 > fc0 - c0 else (r0, c0, r1, fc0 - m(6))
    return (fr1 + m(6), c0, r1, c1) if r1 - fr1 > fr0 - r0 else (r0, c0, fr0 - m(6), c1)


def _level(terrain: np.ndarray, rect: Rect) -> None:
    r0, c0, r1, c1 = rect
    terrain[r0:r1, c0:c1] = np.float32(terrain[r0:r1, c0:c1].mean())


def _house(rng, bid, lot: Rect, terrain, m) -> Building | None:
    """A detached house set back from the lot's edge, gable roof, one or two storeys."""
    r0, c0, r1, c1 = lot
    fh, fw = m(rng.uniform(8.0, 14.0)), m(rng.uniform(9.0, 16.0))
    if r1 - r0 < fh + m(6) or c1 - c0 < fw + m(6):
        return None
    rr = r0 + m(3) + int(rng.integers(max(1, (r1 - r0) - fh - m(6))))
    cc = c0 + m(3) + int(rng.integers(max(1, (c1 - c0) - fw - m(6))))
    rect = (rr, cc, rr + fh, cc + fw)
    base = float(terrain[rect[0]:rect[2], rect[1]:rect[3]].max())
    flat = rng.random() < 0.15
    return Building(id=bid, rect=rect, notch=None, base=base, height=float(rng.uniform(3.0, 6.5)),
                    roof="flat" if flat else "gable", ridge_along_rows=bool(fh >= fw),
                    pitch_deg=float(rng.uniform(28.0, 45.0)), parapet=float(rng.uniform(0.3, 0.6)) if flat else 0.0)


def _hedges(rng, lot: Rect, m) -> list[Hedge]:
    """Hedges along some of the lot's edges (a garden's boundary), 1-2 m tall."""
    r0, c0, r1, c1 = lot
    t = m(rng.uniform(0.6, 1.1))
    edges = [(r0, c0, r0 + t, c1), (r1 - t, c0, r1, c1), (r0, c0, r1, c0 + t), (r0, c1 - t, r1, c1)]
    height = float(rng.uniform(1.0, 2.0))
    return [Hedge(e, height) for e in edges if rng.random() < 0.45]


def _tree_clusters(rng, block: Rect, m) -> list[Tree]:
    """Clumps of 5-25 trees with lawn between them (a park)."""
    r0, c0, r1, c1 = block
    out = []
    for _ in range(int(rng.integers(2, 6))):
        cr, cc = rng.uniform(r0 + m(10), r1 - m(10)), rng.uniform(c0 + m(10), c1 - m(10))
        spread = m(rng.uniform(6.0, 18.0))
        for _ in range(int(rng.integers(5, 26))):
            row = float(np.clip(cr + rng.normal(0, spread), r0 + m(3), r1 - m(3)))
            col = float(np.clip(cc + rng.normal(0, spread), c0 + m(3), c1 - m(3)))
            out.append(make_tree(rng, row, col, m))
    return out


def _tree_row(rng, block: Rect, m) -> list[Tree]:
    """A row of evenly spaced trees along one edge of a sports ground."""
    r0, c0, r1, c1 = block
    step = m(rng.uniform(7.0, 10.0))
    side = int(rng.integers(4))
    if side < 2:
        row = r0 + m(3) if side == 0 else r1 - m(3)
        return [make_tree(rng, row, c, m) for c in range(c0 + m(4), c1 - m(4), step)]
    col = c0 + m(3) if side == 2 else c1 - m(3)
    return [make_tree(rng, r, col, m) for r in range(r0 + m(4), r1 - m(4), step)]

"""The map's world years before the flight (a time gap): buildings put up since are
bare soil in it, trees planted since are missing and the others smaller, and it was
flown in winter (leaf-off crowns and winter lawns, which ``rasterize`` draws, and a
low sun)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from deco_tools.synth.city import CityLayout
from deco_tools.synth.surface import Sun

BUILT_SINCE_SHARE = 0.15      # buildings of the flight missing from the map
PLANTED_SINCE_SHARE = 0.25    # trees of the flight missing from the map
GROWTH = 0.75                 # the map's crowns against the flight's (radius and thickness)
SITE_RGB = (0.55, 0.47, 0.37)  # bare soil of a construction site


@dataclass(frozen=True)
class EarlierWorld:
    layout: CityLayout
    sites: tuple[tuple[int, int, int, int], ...]   # footprints (cells) of the buildings built since
    trees_missing: int
    drawn: CityLayout            # the earlier layout with the buildings built since, for rasterize(razed=)
    built_since: frozenset[int]  # their ids


def earlier_world(layout: CityLayout, rng: np.random.Generator) -> EarlierWorld:
    """The layout as it was years before the flight."""
    buildings = layout.buildings
    k = int(round(BUILT_SINCE_SHARE * len(buildings)))
    gone = {buildings[i].id for i in rng.choice(len(buildings), size=k, replace=False)} if k else set()
    keep_trees = rng.random(len(layout.trees)) >= PLANTED_SINCE_SHARE
    trees = tuple(replace(t, radius=t.radius * GROWTH, crown=t.crown * GROWTH)
                  for t, keep in zip(layout.trees, keep_trees) if keep)
    earlier = replace(layout, buildings=tuple(b for b in buildings if b.id not in gone),
                      roof_details=tuple(d for d in layout.roof_details if d.building not in gone), trees=trees)
    sites = tuple(b.rect for b in buildings if b.id in gone)
    drawn = replace(earlier, buildings=buildings, roof_details=layout.roof_details)
    return EarlierWorld(earlier, sites, int(len(layout.trees) - len(trees)), drawn, frozenset(gone))


def paint_sites(albedo: np.ndarray, sites, tex_factor: int, rng: np.random.Generator) -> None:
    """Rough bare soil where a building has been put up since (in place)."""
    f = tex_factor
    for r0, c0, r1, c1 in sites:
        sl = np.s_[r0 * f:r1 * f, c0 * f:c1 * f]
        shape = albedo[sl].shape[:2]
        albedo[sl] = np.asarray(SITE_RGB, np.float32) * rng.uniform(0.85, 1.15, shape)[..., None].astype(np.float32)


def winter_sun(sun: Sun, rng: np.random.Generator) -> Sun:
    return Sun((sun.azimuth_deg + rng.uniform(-25.0, 25.0)) % 360.0, float(rng.uniform(18.0, 30.0)))


"""Camera trajectories (random viewpoints, lawnmower, orbit, transect) in the
project's attitude convention, continuous in time so that IMU samples can be drawn
from them.

Every frame must see only the map: the border rays of the image, clipped at the far
range, have to end inside it (see :func:`footprint_inside`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deco_core.attitude import Attitude, camera_to_world
from deco_core.camera import Intrinsics
from deco_tools.synth.raycast import FastHeightfieldTracer

_MARGIN_M = 5.0
_CLEARANCE_M = 15.0


@dataclass(frozen=True)
class TrajectoryPlan:
    kind: str
    key_times: np.ndarray       # (K,) s
    key_positions: np.ndarray   # (K, 3) local ENU
    key_attitudes: np.ndarray   # (K, 3) yaw, pitch, roll degrees
    smooth_stops: bool          # random viewpoints: ease in/out between keys (stop at each)

    def sample(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N, 3) and attitudes (N, 3: yaw, pitch, roll) at ``times``. A
        flight that does not stop at its keys passes them on a cubic Hermite curve
        (Catmull-Rom tangents): its velocity is continuous, so the IMU's acceleration
        is the path's, not spikes at the keys."""
        times = np.asarray(times, float)
        k = np.clip(np.searchsorted(self.key_times, times, side="right") - 1, 0, len(self.key_times) - 2)
        t0, t1 = self.key_times[k], self.key_times[k + 1]
        a = np.clip((times - t0) / (t1 - t0), 0.0, 1.0)
        p0, p1 = self.key_positions[k], self.key_positions[k + 1]
        if self.smooth_stops:
            a = a * a * a * (a * (6 * a - 15) + 10)  # quintic ease: zero velocity and acceleration at keys
            pos = p0 + a[:, None] * (p1 - p0)
        else:
            v = np.gradient(self.key_positions, self.key_times, axis=0)
            span, b = (t1 - t0)[:, None], a[:, None]
            pos = (p0 * (2 * b**3 - 3 * b**2 + 1) + v[k] * span * (b**3 - 2 * b**2 + b)
                   + p1 * (3 * b**2 - 2 * b**3) + v[k + 1] * span * (b**3 - b**2))
        att0, att1 = self.key_attitudes[k], self.key_attitudes[k + 1]
        d = att1 - att0
        d[:, 0] = (d[:, 0] + 180.0) % 360.0 - 180.0  # shortest yaw arc
        att = att0 + a[:, None] * d
        att[:, 0] = (att[:, 0] + 180.0) % 360.0 - 180.0
        return pos, att


def plan_trajectory(kind: str, rng: np.random.Generator, n_frames: int, frame_rate_hz: float,
                    tracer: FastHeightfieldTracer, terrain_at, intrinsics: Intrinsics, pitch_range: tuple[float, float],
                    altitude_range: tuple[float, float], roll_max: float, max_range: float,
                    speed_mps: float) -> TrajectoryPlan:
    """Plan a trajectory whose frames (at ``k / frame_rate_hz``) all keep their
    footprint inside the map."""
    dt = 1.0 / frame_rate_hz
    if kind == "random":
        return _random(rng, n_frames, dt, tracer, terrain_at, intrinsics, pitch_range, altitude_range, roll_max, max_range)
    if kind in ("lawnmower", "orbit"):
        return _structured(kind, rng, n_frames, dt, tracer, terrain_at, intrinsics, pitch_range, altitude_range,
                           roll_max, max_range, speed_mps)
    if kind == "transect":
        return _transect(rng, n_frames, dt, tracer, terrain_at, intrinsics, pitch_range, altitude_range, roll_max,
                         max_range, speed_mps)
    raise ValueError(f"unknown trajectory kind {kind!r}; expected random, lawnmower, orbit or transect")


def footprint_inside(tracer: FastHeightfieldTracer, position: np.ndarray, attitude: Attitude,
                     intrinsics: Intrinsics, max_range: float, margin: float = _MARGIN_M) -> bool:
    """True when every image-border ray, clipped at ``max_range``, ends inside the map."""
    r = tracer.raster
    R = camera_to_world(attitude)
    uv = border_pixels(intrinsics)
    d = intrinsics.rays(uv) @ R.T
    hits = tracer.trace(position, d, max_range)
    t = np.where(np.isfinite(hits.t), hits.t, max_range / np.linalg.norm(d, axis=1))
    end = position + t[:, None] * d
    x, y = end[:, 0], end[:, 1]
    px, py = position[0], position[1]
    return bool(np.all((x > r.west + margin) & (x < r.east - margin) & (y > r.south + margin) & (y < r.north - margin))
                and r.west + margin < px < r.east - margin and r.south + margin < py < r.north - margin)


def border_pixels(K: Intrinsics, n: int = 12) -> np.ndarray:
    us = np.linspace(0, K.width - 1, n)
    vs = np.linspace(0, K.height - 1, n)
    return np.concatenate([np.column_stack([us, np.zeros(n)]), np.column_stack([us, np.full(n, K.height - 1.0)]),
                           np.column_stack([np.zeros(n), vs]), np.column_stack([np.full(n, K.width - 1.0), vs])])


def _clearance_ok(tracer, position, clearance=_CLEARANCE_M) -> bool:
    """The camera must fly above every surface within 30 m."""
    return position[2] > _top_near(tracer, position[0], position[1]) + clearance


def _top_near(tracer, x, y) -> float:
    """The highest surface within 30 m of (x, y); inf off the map."""
    r = tracer.raster
    row, col = r.cell_of(x, y)
    k = int(30.0 / r.gsd)
    win = r.heights[max(row - k, 0):row + k, max(col - k, 0):col + k]
    return float(np.nanmax(win)) if win.size else np.inf


def _draw_pitch(rng, pitch_range) -> float:
    """Uniform in the range, except that a range reaching nadir (the nadir preset)
    concentrates near 90 degrees as survey flights do (density rising towards nadir)."""
    lo, hi = pitch_range
    if hi >= 90.0 and lo >= 45.0:
        return float(hi - (hi - lo) * rng.random() ** 3)
    return float(rng.uniform(lo, hi))


def _draw_altitude(rng, pitch_range, lo, hi) -> float:
    """Survey-style nadir flights (a range reaching nadir) use the upper half of the
    altitude band, low-altitude oblique flights (a range ending above 70 degrees) the
    lower half, mixed flights all of it."""
    mid = 0.5 * (lo + hi)
    if pitch_range[0] >= 45.0 and pitch_range[1] >= 90.0:
        return float(rng.uniform(mid, hi))
    if pitch_range[1] <= 70.0:
        return float(rng.uniform(lo, mid))
    return float(rng.uniform(lo, hi))


def _random(rng, n, dt, tracer, terrain_at, K, pitch_range, alt_range, roll_max, max_range) -> TrajectoryPlan:
    r = tracer.raster
    half = 0.5 * (r.east - r.west)
    cx, cy = 0.5 * (r.east + r.west), 0.5 * (r.north + r.south)
    pos, att = [], []
    for i in range(n):
        for _ in range(2000):
            pitch = _draw_pitch(rng, pitch_range)
            yaw = rng.uniform(-180.0, 180.0)
            roll = rng.uniform(-roll_max, roll_max)
            # keep the optical-axis range within 60% of the far clip so the view is mostly scene, not haze
            cap = float(np.clip(0.6 * max_range * np.sin(np.radians(pitch)), alt_range[0], alt_range[1]))
            alt = _draw_altitude(rng, pitch_range, alt_range[0], cap)
            gx, gy = cx + rng.uniform(-0.8, 0.8) * half, cy + rng.uniform(-0.8, 0.8) * half
            back = alt / np.tan(np.radians(max(pitch, 1e-3)))
            psi = np.radians(yaw)
            x, y = gx - back * np.sin(psi), gy - back * np.cos(psi)
            if not (r.west < x < r.east and r.south < y < r.north):
                continue
            p = np.array([x, y, terrain_at(x, y) + alt])
            a = Attitude(yaw, pitch, roll)
            if _clearance_ok(tracer, p) and footprint_inside(tracer, p, a, K, max_range):
                pos.append(p)
                att.append(a.as_tuple())
                break
        else:
            raise ValueError(f"could not place random viewpoint {i} with its footprint inside the {2 * half:.0f} m "
                             f"map (pitch {pitch_range}, altitude {alt_range}, max_range {max_range}); "
                             f"use a larger tile_m or a smaller max_range_m")
    pos, att = np.array(pos), np.array(att)
    times = np.arange(n) * dt
    if n == 1:
        times, pos, att = np.array([0.0, dt]), np.repeat(pos, 2, 0), np.repeat(att, 2, 0)
    return TrajectoryPlan("random", times, pos, att, smooth_stops=True)


def _structured(kind, rng, n, dt, tracer, terrain_at, K, pitch_range, alt_range, roll_max, max_range, speed):
    r = tracer.raster
    half = 0.5 * (r.east - r.west)
    cx, cy = 0.5 * (r.east + r.west), 0.5 * (r.north + r.south)
    lo, hi = pitch_range
    for pitch in np.linspace(0.5 * (lo + hi), hi, 9):
        # oscillations of pitch and roll stay inside the preset
        amp = min(4.0, pitch - lo, hi - pitch)
        alt = alt_range[0] if kind == "lawnmower" else float(np.clip(120.0, *alt_range))
        reach = _reach(K, Attitude(0.0, pitch - amp, roll_max), alt, max_range)
        if kind == "lawnmower":
            inner = half - reach - 3 * _MARGIN_M
            if inner >= 0.25 * half:
                plan = _lawnmower(rng, n, dt, inner, cx, cy, alt, pitch, amp, roll_max, speed, terrain_at)
            else:
                continue
        else:
            radius = alt / np.tan(np.radians(pitch))
            if radius + _MARGIN_M * 3 > half or reach - radius > half - 3 * _MARGIN_M:
                continue
            plan = _orbit(rng, n, dt, radius, cx, cy, alt, pitch, amp, roll_max, speed, terrain_at)
        ok = all(footprint_inside(tracer, p, Attitude(*a), K, max_range) and _clearance_ok(tracer, p)
                 for p, a in zip(*plan.sample(np.arange(n) * dt)))
        if ok:
            return plan
    raise ValueError(f"no {kind} trajectory fits the {2 * half:.0f} m map with pitch {pitch_range} and altitude "
                     f"{alt_range} at max_range {max_range} m; use a larger tile_m or a smaller max_range_m")


def check_transect_length(n_frames: int, frame_rate_hz: float, speed_mps: float, map_m: float) -> None:
    """A ValueError when a transect's track alone is longer than the map's side."""
    length = speed_mps * (n_frames - 1) / frame_rate_hz
    if length >= map_m - 2 * _MARGIN_M:
        raise ValueError(f"no transect of {n_frames} frames ({length:.0f} m at {speed_mps:g} m/s) fits the "
                         f"{map_m:.0f} m map; use more or larger tiles (--map-tiles, --tile-m) or fewer frames")


def _transect(rng, n, dt, tracer, terrain_at, K, pitch_range, alt_range, roll_max, max_range,
              speed) -> TrajectoryPlan:
    """A straight line across the map along its middle row of tiles, eastwards or
    westwards within 10 degrees, at one height (the highest ground under it plus the
    lowest altitude, or higher to clear the tallest building near it), centred so that the camera's track and the track of what it looks
    at (the optical axis's ground point) are equally far into the map's two halves."""
    r = tracer.raster
    cx, cy = 0.5 * (r.east + r.west), 0.5 * (r.north + r.south)
    heading = float(rng.choice([90.0, -90.0]) + rng.uniform(-10.0, 10.0))
    u = np.array([np.sin(np.radians(heading)), np.cos(np.radians(heading))])
    times = np.arange(0.0, (n - 1) * dt + 1e-9 + dt, min(dt, 0.25))
    length = speed * (n - 1) * dt
    lo, hi = pitch_range
    alt = alt_range[0]
    for pitch in np.linspace(0.5 * (lo + hi), hi, 9):
        amp = min(4.0, pitch - lo, hi - pitch)
        ahead = alt / np.tan(np.radians(pitch))
        s = times * speed - 0.5 * (length + ahead)
        x, y = cx + s * u[0], cy + s * u[1]
        m = _MARGIN_M
        if not np.all((x > r.west + m) & (x < r.east - m) & (y > r.south + m) & (y < r.north - m)):
            continue
        z = max(max(terrain_at(a, b) for a, b in zip(x, y)) + alt,
                max(_top_near(tracer, a, b) for a, b in zip(x, y)) + _CLEARANCE_M + 1.0)
        pos = np.column_stack([x, y, np.full(len(times), z)])
        att = np.column_stack([np.full(len(times), heading), pitch + _oscillation(rng, times, amp, 23.0),
                               _oscillation(rng, times, roll_max, 17.0)])
        plan = TrajectoryPlan("transect", times, pos, att, smooth_stops=False)
        if all(footprint_inside(tracer, p, Attitude(*a), K, max_range) and _clearance_ok(tracer, p)
               for p, a in zip(*plan.sample(np.arange(n) * dt))):
            return plan
    raise ValueError(f"no transect of {n} frames ({length:.0f} m at {speed:g} m/s) fits the {r.east - r.west:.0f} m "
                     f"map with pitch {pitch_range} and altitude {alt_range} at max_range {max_range} m; use more "
                     f"or larger tiles (--map-tiles, --tile-m), fewer frames or a smaller max_range_m")


def _reach(K, attitude, alt, max_range) -> float:
    """Largest horizontal distance from the camera of the clipped border rays over flat ground."""
    d = K.rays(border_pixels(K)) @ camera_to_world(attitude).T
    norm = np.linalg.norm(d, axis=1)
    t = np.where(d[:, 2] < 0, alt / np.maximum(-d[:, 2], 1e-9), np.inf)
    t = np.minimum(t, max_range / norm)
    return float(np.max(np.hypot(d[:, 0], d[:, 1]) * t))


def _oscillation(rng, times, amp, period):
    phase = rng.uniform(0, 2 * np.pi)
    return amp * np.sin(2 * np.pi * times / period + phase)


def _lawnmower(rng, n, dt, inner, cx, cy, alt, pitch, amp, roll_max, speed, terrain_at) -> TrajectoryPlan:
    spacing = min(60.0, inner)
    turn = 0.5 * spacing
    strip = 2 * inner - 2 * turn
    times = np.arange(0.0, (n - 1) * dt + 1e-9 + dt, min(dt, 0.25))
    s = times * speed
    n_strips = int(np.floor(2 * inner / spacing))   # >= 2: spacing <= inner
    pos = np.zeros((len(s), 3))
    yaw = np.zeros(len(s))
    for i, si in enumerate(s):
        lap = int(si // (strip + np.pi * turn))
        u = si - lap * (strip + np.pi * turn)
        row, side = _strip_row(lap, n_strips), _strip_row(lap + 1, n_strips) - _strip_row(lap, n_strips)
        direction = 1.0 if (lap % 2 == 0) else -1.0
        y0 = cy - inner + turn + row * spacing
        if u < strip:
            x = cx + direction * (u - 0.5 * strip)
            y = y0
            heading = 90.0 if direction > 0 else -90.0
        else:
            ang = (u - strip) / turn  # semicircle towards the next strip, on its side
            x = cx + direction * (0.5 * strip + turn * np.sin(ang))
            y = y0 + side * turn * (1 - np.cos(ang))
            heading = (90.0 if direction > 0 else -90.0) - direction * side * np.degrees(ang)
        pos[i] = (x, y, terrain_at(x, y) + alt)
        yaw[i] = heading
    att = np.column_stack([(yaw + 180.0) % 360.0 - 180.0, pitch + _oscillation(rng, times, amp, 23.0),
                           _oscillation(rng, times, roll_max, 17.0)])
    return TrajectoryPlan("lawnmower", times, pos, att, smooth_stops=False)


def _strip_row(lap: int, n_strips: int) -> int:
    """The strip flown on ``lap``: up the rows and back down over the same strips
    (0, 1, .., n-1, n-2, .., 0, 1, ..), so that every turn joins two neighbouring
    strips and the flight has no jump however long it is."""
    k = lap % (2 * (n_strips - 1))
    return k if k < n_strips else 2 * (n_strips - 1) - k


def _orbit(rng, n, dt, radius, cx, cy, alt, pitch, amp, roll_max, speed, terrain_at) -> TrajectoryPlan:
    times = np.arange(0.0, (n - 1) * dt + 1e-9 + dt, min(dt, 0.25))
    omega = speed / radius
    theta0 = rng.uniform(0, 2 * np.pi)
    ang = theta0 + omega * times
    x, y = cx + radius * np.sin(ang), cy + radius * np.cos(ang)
    pos = np.column_stack([x, y, [terrain_at(a, b) + alt for a, b in zip(x, y)]])
    yaw = np.degrees(ang) + 180.0  # towards the centre
    att = np.column_stack([(yaw + 180.0) % 360.0 - 180.0, pitch + _oscillation(rng, times, amp, 31.0),
                           _oscillation(rng, times, roll_max, 19.0)])
    return TrajectoryPlan("orbit", times, pos, att, smooth_stops=False)

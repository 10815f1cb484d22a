"""The names of a frame's timed stages and of the passes they run in.

``LocalizationResult.timings_ms`` is keyed by ``stage_key``: the stage's name for the
first pass and the frame as a whole ("match"), ``PASS.stage`` for the others
("refined.match", "full.match" for the first pass redone at full size, "track.match"
for a tracked frame), so every
consumer (~/status stage_names, bench rows, sweeps) splits a key the same way.
"""

from __future__ import annotations

import enum


class Stage(str, enum.Enum):
    REFERENCE = "reference"
    """Plan the reference patch and fetch its features."""
    DEPTH = "depth"
    """The depth source (first pass ranked by depth)."""
    COVIS = "covis"
    """Depth -> co-visibility map."""
    DEPTH_CHECK = "depth_check"
    """The do-no-harm check of a learned co-visibility map."""
    DETECT = "detect"
    SELECT = "select"
    DESCRIBE = "describe"
    """Descriptions of the selected keypoints (split detectors)."""
    MATCH = "match"
    LIFT = "lift"
    """Reference keypoints -> 3D with the DSM."""
    PNP = "pnp"
    RENDER = "render"
    """The DSM rendered at the first pass's pose (refined pass)."""
    TOTAL = "total"
    WAIT = "wait"
    """How long the frame waited for the localizer before it started (Frame.waited_s; not
    in total)."""


class Pass(str, enum.Enum):
    FIRST = "first"
    FULL = "full"
    """The first pass redone at full size after its cheap version failed."""
    REFINED = "refined"
    TRACK = "track"
    """A frame tracked against the map from the predicted pose (guided matching)."""
    RETRACK = "retrack"
    """The same with the pipeline's detector, after the tracked frames' own detector lost the track."""
    ESCALATE = "escalate"
    """The same with tracking.escalate_top_k keypoints of the tracked detection (or of a
    detection at the pipeline's image size, tracking.escalate_full_size, which the
    relocalization then reuses), after the attempts with tracking.top_k found too
    little support."""


def stage_key(stage: Stage, run: Pass = Pass.FIRST) -> str:
    return stage.value if run is Pass.FIRST else f"{run.value}.{stage.value}"


def split_stage_key(key: str) -> tuple[Pass, Stage]:
    """The pass and the stage of a ``timings_ms`` key (ValueError: not one)."""
    head, _, name = key.rpartition(".")
    return (Pass(head) if head else Pass.FIRST), Stage(name)

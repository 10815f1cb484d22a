"""Shared fixtures, test tiers and ROS isolation.

Tiers (markers, registered in pytest.ini): ``models`` needs the exported ONNX models,
``ros`` starts ROS nodes or node processes, ``slow`` generates scenes beyond the small
cached one or runs the torch export environment, ``browser`` opens a page in headless
Chromium. ``make test-fast`` runs what carries none of them (no root, no browser
install); ``make test`` runs everything.

ROS: every rclpy context and every node subprocess of this session runs on a ROS
domain of its own, discovered on this host only, so a replay or a node running beside
the tests cannot talk to them (and the reverse).
"""

import functools
import os

import pytest

os.environ["ROS_DOMAIN_ID"] = str(100 + os.getpid() % 100)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from scenes import SMALL_OBLIQUE, SMALL_OBLIQUE_NAME  # noqa: E402


@pytest.fixture(scope="session")
def scene():
    """The small oblique scene (8 frames), generated once and cached by content."""
    from deco_tools.dataset import load_scene
    from deco_tools.scene_cache import cached_scene

    return load_scene(cached_scene(SMALL_OBLIQUE, SMALL_OBLIQUE_NAME))


@pytest.fixture(scope="session")
def refmap(scene):
    from deco_core.config import LocalizerConfig
    from deco_tools.evaluate import scene_reference_map

    return scene_reference_map(scene, LocalizerConfig())


@pytest.fixture(scope="session")
def sessions(refmap):
    """The models and caches of the small scene's localizers: each detector, matcher and
    depth model is loaded once per test run."""
    from deco_core.assembly import SharedSessions

    return SharedSessions(refmap)


@pytest.fixture(scope="session")
def localizers(refmap, sessions):
    """``localizers(config)``: a Localizer on the small scene wired as the node wires it
    (deco_core.assembly), its models shared across tests."""
    from deco_core.assembly import build_localizer

    return functools.partial(build_localizer, refmap=refmap, shared=sessions)

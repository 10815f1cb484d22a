"""Small generated scenes shared by the end-to-end tests (built once, cached by content)."""

from deco_core.config import LocalizerConfig
from deco_tools.dataset import load_scene
from deco_tools.evaluate import scene_reference_map
from deco_tools.synth.generate import generate_scene
from deco_tools.synth.options import SynthOptions

SMALL_OBLIQUE = SynthOptions(preset="oblique", frames=8, seed=11, tile_m=400.0, altitude_min_m=80.0,
                             altitude_max_m=160.0)
SMALL_OBLIQUE_NAME = "test-oblique"

# A 5 Hz lawnmower flight: consecutive frames 2.4 m apart, as a tracker sees them.
SMALL_SEQUENCE = SynthOptions(preset="oblique", trajectory="lawnmower", frames=12, frame_rate_hz=5.0, seed=13,
                              tile_m=400.0, max_range_m=250.0, camera="320x240", altitude_min_m=80.0,
                              altitude_max_m=160.0)
SMALL_SEQUENCE_NAME = "test-sequence-5hz"


def generated(options: SynthOptions, root):
    """A scene generated into ``root``, loaded, with its map in the scene's frame."""
    generate_scene(options, root)
    scene = load_scene(root)
    return scene, scene_reference_map(scene, LocalizerConfig())

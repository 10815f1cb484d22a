"""Small generated scenes shared by the end-to-end tests (built once, cached by content)."""

from deco_tools.synth.options import SynthOptions

SMALL_OBLIQUE = SynthOptions(preset="oblique", frames=8, seed=11, tile_m=400.0, altitude_min_m=80.0,
                             altitude_max_m=160.0)
SMALL_OBLIQUE_NAME = "test-oblique"

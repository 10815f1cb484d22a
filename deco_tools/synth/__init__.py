"""Procedural low-altitude scene generator and renderer (test and benchmark data).

Entry point: :func:`deco_tools.synth.generate.generate_scene`. The heightfield ray
caster is the core's (:mod:`deco_core.heightfield`, shared with the ``dsm_render``
depth source); :mod:`.raycast` compiles its traversal with numba for rendering speed.
"""

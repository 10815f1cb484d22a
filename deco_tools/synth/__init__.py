"""Procedural low-altitude scene generator and renderer (test and benchmark data).

Entry point: :func:`deco_tools.synth.generate.generate_scene`. The heightfield ray
caster shared with the ``dsm_render`` depth source lives in :mod:`.raycast`.
"""

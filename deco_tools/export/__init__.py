"""Exporter that turns the weights shipped in PyPI wheels into ONNX files.

Everything in this subpackage imports torch and runs only inside the export
environment (`.venv-export`, created by `deco models export`). Runtime modules of
`deco_core.models` never import it; they start it as a subprocess
(`python -m deco_tools.export`).
"""

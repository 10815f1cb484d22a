"""Models on onnxruntime: detectors, matchers and depth sources.

One module per concept; import from them directly (this package imports nothing
so that `deco_tools.export`, which runs in the torch export environment,
does not pull the runtime dependencies):

- `features`:  Features and Matches, the values that cross module boundaries
- `session`:   onnxruntime session factory (providers with fallback, threads, warm-up)
- `registry`:  model names -> cached ONNX files and their manifest entries
- `exporting`: `deco models export`: the export environment and the cache
- `detectors`: Detector interface, ONNX detectors (ALIKED, DISK), OpenCV SIFT
- `matchers`:  Matcher interface, LightGlue-ONNX, mutual nearest neighbour
- `depth`:     DepthSource interface, ONNX monocular depth presets, oracle depth
- `bench`:     `deco models bench`
- `command`:   the `deco models` subcommand
- `weights/`:  DECO-MDE, the depth model we train and ship (`deco mde`, docs/models.md)

torch is never imported here; `export/` and `training/` (DECO-MDE's network and
training loop) are the only places that do, and they run in the export environment.
"""

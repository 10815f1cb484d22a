"""Models on onnxruntime: detectors, matchers and depth sources.

One module per concept; import from them directly (this package imports nothing, so
that DECO-MDE's training in the torch export environment can import `depth` without
pulling the runtime dependencies):

- `features`:      Features and Matches, the values that cross module boundaries
- `session`:       onnxruntime session factory (providers with fallback, threads, warm-up)
- `registry`:      model names -> cached ONNX files and their manifest entries
- `pipelines`:     named detector + matcher pairings, checked as a pair
- `detectors`:     Detector interface, ONNX detectors (ALIKED, DISK, XFeat), OpenCV SIFT
- `matchers`:      Matcher interface, LightGlue-ONNX, mutual nearest neighbour
- `depth`:         DepthSource interface, ONNX monocular depth presets, oracle depth
- `dsm_render`:    the DSM rendered at a pose, as a depth source and for the second pass
- `depth_factory`: the configured depth source, made in one place
- `weights/`:      DECO-MDE, the depth model we train and ship (`deco mde`, docs/models.md)

torch is never imported here: exporting the models (`deco models export`) and
training DECO-MDE are `deco_tools` (`export/`, `mde/training/`), run in the export
environment as subprocesses.
"""

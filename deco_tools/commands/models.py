"""`deco models export | bench`."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from deco_core.models import registry


def _export(args: argparse.Namespace) -> int:
    from deco_tools import model_export as exporting
    from deco_tools.model_quantize import QuantizationError

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    reg = registry.ModelRegistry(args.cache_dir)
    try:
        if args.for_config:
            entries = _export_for_config(args, reg)
        else:
            entries = exporting.ensure_exported(args.models or None, args.num_keypoints, reg, Path(args.venv),
                                                args.force, args.layers, args.quantize, args.split)
    except (KeyError, ValueError, exporting.ExportError, QuantizationError) as error:
        logging.getLogger(__name__).error("%s", error.args[0] if isinstance(error, KeyError) else error)
        return 2
    labels = [e.name + (f" {e.manifest['options']['part']}" if "part" in e.manifest.get("options", {}) else "")
              for e in entries]
    if args.json:
        print(json.dumps({label: str(e.path) for label, e in zip(labels, entries)}, indent=2))
    else:
        for label, e in zip(labels, entries):
            print(f"{label:28s} {e.path}")
    return 0


def _export_for_config(args: argparse.Namespace, reg: registry.ModelRegistry) -> list[registry.ModelEntry]:
    """The detectors and matchers a localizer configuration loads, in their variants (the
    full-budget frames' LightGlue layers beside the pipeline's, the tracked frames' own
    detector where they are planned for another: the pipeline's tracker or
    tracking.detector)."""
    from deco_core.config import full_budget_config, load_config, tracking_config
    from deco_core.models import pipelines
    from deco_tools import model_export as exporting

    config = load_config(args.for_config)
    m = config.models
    entries = []
    for d in dict.fromkeys([m, tracking_config(config, planned=True).models]):
        if pipelines.detector(d.detector_name).backend == "onnx":
            entries += exporting.ensure_exported([d.detector_name], args.num_keypoints, reg, Path(args.venv),
                                                 args.force, precision=d.detector_precision, split=d.splits_detector)
    if pipelines.matcher(m.matcher_name).backend == "onnx":
        for layers in sorted({m.matcher_layers, full_budget_config(config).models.matcher_layers}):
            entries += exporting.ensure_exported([m.matcher_name], args.num_keypoints, reg, Path(args.venv),
                                                 args.force, layers, m.matcher_precision)
    return entries


def _bench(args: argparse.Namespace) -> int:
    from deco_tools import model_bench as bench

    reg = registry.ModelRegistry(args.cache_dir)
    try:
        rows = bench.run(reg, args.num_keypoints, args.repeats, args.threads, args.models or None,
                         tuple(args.providers.split(",")), args.layers, args.precision)
    except (KeyError, ValueError, registry.ModelNotFoundError) as error:
        logging.getLogger(__name__).error("%s", error.args[0])
        return 2
    print(json.dumps(rows, indent=2) if args.json else bench.format_table(rows))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    from deco_tools.model_export import DEFAULT_EXPORT_VENV

    parser = subparsers.add_parser("models", help="export ONNX models from the weight wheels; benchmark them")
    sub = parser.add_subparsers(dest="models_command", required=True)

    export = sub.add_parser("export", help="export missing models into the cache (no-op when current)")
    export.add_argument("models", nargs="*", metavar="MODEL",
                        help=f"models to export (default: all of {', '.join(registry.MODELS)})")
    export.add_argument("--num-keypoints", type=int, default=registry.DEFAULT_NUM_KEYPOINTS,
                        help="detector candidate count fixed at export (default %(default)s)")
    export.add_argument("--layers", type=int, default=0,
                        help="matchers: a truncated export keeping the first N LightGlue layers (default: all)")
    export.add_argument("--quantize", choices=registry.PRECISIONS, default="fp32",
                        help="int8: also write the dynamically quantised models, kept only when they keep >= 95%% "
                             "of the correct matches on the parity pair")
    export.add_argument("--split", action="store_true",
                        help="detectors with a per-keypoint descriptor head (aliked-n16): also export it as its own "
                             "graph beside a keypoints graph, so a frame describes only what it selects "
                             "(models.describe_selected)")
    export.add_argument("--for-config", metavar="YAML",
                        help="export the detector and matcher this localizer configuration loads, truncated and "
                             "quantised as it says (config/deco.yaml: the default's)")
    export.add_argument("--cache-dir", type=Path, default=None, help="default: $XDG_CACHE_HOME/deco/models")
    export.add_argument("--venv", default=str(DEFAULT_EXPORT_VENV), help="export environment (default %(default)s)")
    export.add_argument("--force", action="store_true", help="re-export even when cached")
    export.add_argument("--json", action="store_true")
    export.set_defaults(func=_export)

    bench = sub.add_parser("bench", help="onnxruntime timings, median of N runs")
    bench.add_argument("models", nargs="*", metavar="MODEL", help="models to time (default: all)")
    bench.add_argument("--num-keypoints", type=int, default=registry.DEFAULT_NUM_KEYPOINTS)
    bench.add_argument("--repeats", type=int, default=5)
    bench.add_argument("--threads", type=int, default=0, help="intra-op threads (0: onnxruntime default)")
    bench.add_argument("--providers", default="cpu",
                       help="comma-separated, in priority order: cpu, cuda, tensorrt (default %(default)s); an "
                            "unavailable one falls back to the next with a warning, and the table names the one used")
    bench.add_argument("--layers", type=int, default=0, help="time the matchers' truncated export (default: all)")
    bench.add_argument("--precision", choices=registry.PRECISIONS, default="fp32", help="time the int8 exports")
    bench.add_argument("--cache-dir", type=Path, default=None)
    bench.add_argument("--json", action="store_true")
    bench.set_defaults(func=_bench)

"""The flight report: one self-contained HTML page (figures inlined as PNG data, styles
inline, nothing fetched) plus the same figures as PNG files, the per-frame CSV and,
on request, TUM and KITTI trajectories.

The page's only script checks that every figure decoded and reports one that did not
on the console, so a browser test that finds no console message knows the page is whole.
"""

from __future__ import annotations

import base64
import html
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import yaml

from deco_tools import report_figures, trajectory_io
from deco_tools.flight import DROPPED, GAUSSIAN_INSIDE_2D, Flight, consistency, status_table, summarize_flight
from deco_tools.report_figures import MapBackground

FIGURES = ("trajectory", "timeline", "consistency")
CHECK_SCRIPT = """
window.addEventListener("load", function () {
  document.querySelectorAll("img").forEach(function (img) {
    if (!img.complete || img.naturalWidth === 0) { console.error("figure did not decode: " + img.alt); }
  });
});
"""
STYLE = """
body { font-family: sans-serif; margin: 1.5em auto; padding: 0 1em; max-width: 1150px; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.15em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
td, th { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: left; vertical-align: top;
overflow-wrap: anywhere; }
th { background: #f2f2f2; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
img { max-width: 100%; box-sizing: border-box; border: 1px solid #ddd; } pre { background: #f7f7f7; padding: 0.8em; font-size: 0.8em;
overflow-x: auto; } .bad { color: #b00; } .summary td:first-child { font-weight: bold; }
"""


@dataclass(frozen=True)
class ReportFiles:
    html: Path
    figures: dict[str, Path]
    csv: Path
    trajectories: list[Path] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"html": str(self.html), "figures": {k: str(v) for k, v in self.figures.items()},
                "csv": str(self.csv), "trajectories": [str(p) for p in self.trajectories]}


def write_report(flight: Flight, out: Path, background: MapBackground | None = None, tum: bool = False,
                 kitti: bool = False, notes: tuple[str, ...] = ()) -> ReportFiles:
    """Write the report into ``out`` (created; files of the same names are replaced)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    figures = {
        "trajectory": report_figures.trajectory_figure(flight, out / "trajectory.png", background),
        "timeline": report_figures.timeline_figure(flight, out / "timeline.png"),
        "consistency": report_figures.consistency_figure(flight, out / "consistency.png"),
    }
    csv_path = trajectory_io.write_frames_csv(out / "frames.csv", flight)
    trajectories = []
    if tum:
        trajectories += [trajectory_io.write_tum(out / "fixes.tum", trajectory_io.fix_poses(flight)),
                         trajectory_io.write_tum(out / "reference.tum", trajectory_io.reference_poses(flight))]
    if kitti:
        trajectories += list(trajectory_io.write_kitti(out, flight))
    page = out / "report.html"
    tmp = page.with_suffix(".html.tmp")
    tmp.write_text(render_html(flight, figures, notes))
    tmp.replace(page)
    return ReportFiles(page, figures, csv_path, trajectories)


def _num(v, fmt: str = ".2f", unit: str = "") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:{fmt}}{unit}"


def _table(header: tuple[str, ...] | None, rows: list[tuple], numeric: tuple[int, ...] = (), css: str = "") -> str:
    """An HTML table; ``header`` None for a key/value table."""
    head = f"<tr>{''.join(f'<th>{html.escape(h)}</th>' for h in header)}</tr>" if header else ""
    body = []
    for row in rows:
        cells = "".join(f"<td{' class=num' if i in numeric else ''}>{html.escape(str(v))}</td>"
                        for i, v in enumerate(row))
        body.append(f"<tr>{cells}</tr>")
    cls = f' class="{css}"' if css else ""
    return f"<table{cls}>{head}{''.join(body)}</table>"


def _image(path: Path, alt: str) -> str:
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return f'<p><img alt="{html.escape(alt)}" src="data:image/png;base64,{data}"></p>'


def render_html(flight: Flight, figures: dict[str, Path], notes: tuple[str, ...] = ()) -> str:
    s = summarize_flight(flight)
    c = consistency(flight)
    g = flight.gates
    summary = _table(None, [
        ("frames", s.frames), ("fixes", s.fixes), ("frames dropped (never processed)", s.dropped),
        ("T@1 m / T@3 m (of all frames)", f"{_num(s.t1, '.1f', ' %')} / {_num(s.t3, '.1f', ' %')}"),
        ("median horizontal error", _num(s.median_error_m, ".2f", " m")),
        ("latency median / p95", f"{_num(s.latency_median_ms, '.0f')} / {_num(s.latency_p95_ms, '.0f', ' ms')}"),
        ("reference trajectory", flight.reference_kind),
    ], css="summary")
    statuses = _table(("status", "frames", "reasons (most frequent first)"),
                      [(r.status, r.count, " | ".join(r.reasons)) for r in status_table(flight)], numeric=(1,))
    failed = [(trajectory_io.stamp_seconds(f.stamp_ns), f.status, f.reason) for f in flight.frames if not f.success]
    failed_html = (f"<details><summary>{len(failed)} failed frames, each with its reason</summary>"
                   f"{_table(('image stamp (s)', 'status', 'reason'), failed)}</details>" if failed else
                   "<p>No frame failed.</p>")
    consistency_html = _table(("", "measured", "honest 2D Gaussian"), [
        ("fixes with a covariance and a reference", c.frames, ""),
        ("errors inside the 1-sigma ellipse", _num(c.within_1sigma, ".1f", " %"), f"{GAUSSIAN_INSIDE_2D[1]} %"),
        ("errors inside the 2-sigma ellipse", _num(c.within_2sigma, ".1f", " %"), f"{GAUSSIAN_INSIDE_2D[2]} %"),
        ("mean NEES (horizontal)", _num(c.mean_nees, ".2f"), "2.00"),
    ])
    gates = _table(("gate", "threshold"), [
        ("min inliers", g.min_inliers), ("min inlier ratio", f"{g.min_inlier_ratio:g}"),
        ("max reprojection RMSE", f"{g.max_reprojection_rmse_px:g} px"),
        ("diagnostics latency gate", f"{g.max_latency_ms:g} ms")])
    prov = flight.provenance
    run_rows = [(k, prov[k]) for k in ("utc", "commit", "machine", "load_average") if k in prov]
    run_rows += [(k, v) for k, v in flight.sources.items()]
    models = prov.get("models") or []
    models_html = (_table(("role", "model", "file", "sha256"),
                          [(m.get("role", ""), m.get("name", ""), m.get("file", "") or m.get("missing", ""),
                           m.get("sha256", ""))
                           for m in models]) if models else "<p>Not recorded in this replay.</p>")
    config_html = (f"<pre>{html.escape(yaml.safe_dump(flight.config, sort_keys=False))}</pre>" if flight.config
                   else "<p>Not recorded in this replay.</p>")
    notes_html = "".join(f'<p class="bad">{html.escape(n)}</p>' for n in notes)
    body = f"""<h1>DECO-ROS flight report</h1>
{notes_html}{summary}
<h2>Trajectory</h2>{_image(figures['trajectory'], 'trajectory')}
<h2>Over time</h2>{_image(figures['timeline'], 'timeline')}
<h2>Frame outcomes</h2>{statuses}{failed_html}
<h2>Covariance consistency</h2>{consistency_html}{_image(figures['consistency'], 'consistency')}
<h2>Gates</h2>{gates}
<h2>Run</h2>{_table(None, run_rows, css='summary')}
<h3>Models</h3>{models_html}
<h3>Effective configuration</h3>{config_html}"""
    return (f"<!DOCTYPE html><html lang=en><head><meta charset=utf-8><title>DECO-ROS flight report</title>"
            f"<style>{STYLE}</style></head><body>{body}<script>{CHECK_SCRIPT}</script></body></html>\n")


def summary_json(flight: Flight) -> dict:
    """The report's numbers as one JSON-ready object (NaN as null)."""
    out = {"summary": asdict(summarize_flight(flight)), "consistency": asdict(consistency(flight)),
           "statuses": [asdict(r) for r in status_table(flight)],
           "dropped_stamps": [f.stamp_ns for f in flight.frames if f.status == DROPPED]}
    return finite(out)


def finite(value):
    """NaN and infinities are not JSON: null instead, recursively."""
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    return None if isinstance(value, float) and not math.isfinite(value) else value

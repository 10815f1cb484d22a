"""The flight report and trajectory exports on a deterministic synthetic flight: the
TUM / KITTI / CSV files parse back to what was written, covariance consistency is
computed right, the page is self-contained and names every failure, and a page whose
figure is broken is caught by the browser check the replay test relies on."""

import base64
import csv
import html
import re

import numpy as np
import pytest

from browser import chromium_console
from deco_core.attitude import matrix_to_quaternion, quaternion_to_matrix, rotation_about_axis
from deco_tools.flight import DROPPED, Flight, FlightFrame, Gates, Pose, consistency, status_table, summarize_flight
from deco_tools.report import FIGURES, render_html, write_report
from deco_tools.trajectory_io import CSV_COLUMNS, read_kitti, read_tum, write_frames_csv, write_kitti, write_tum

T0 = 1_700_000_000_123_456_789
GATES = Gates(min_inliers=12, min_inlier_ratio=0.08, max_reprojection_rmse_px=3.0, max_latency_ms=1000.0)


def _pose(x: float, y: float, yaw_deg: float) -> Pose:
    R = rotation_about_axis([0, 0, 1], yaw_deg)
    return Pose(np.array([x, y, 120.0 + 0.01 * x]), matrix_to_quaternion(R))


def synthetic_flight() -> Flight:
    """12 frames 1 s apart: 8 fixes whose whitened errors are 0.5, 1.5 or 3 sigma, two
    rejections, one frame out of the map and one dropped."""
    frames = []
    radii = [0.5, 1.5, 3.0, 0.5, 1.5, 0.5, 0.5, 3.0]
    cov = np.diag([0.25, 0.25, 1.0, 1e-4, 1e-4, 1e-3])  # sigma 0.5 m horizontally
    fix_i = 0
    for i in range(12):
        stamp = T0 + i * 1_000_000_000 + 7
        ref = _pose(10.0 * i, 5.0 * np.sin(i), 15.0 * i)
        if i in (3, 7):
            frames.append(FlightFrame(stamp, "REJECTED_INLIERS", f"{5 + i} inliers < min_inliers=12", num_matches=40,
                                      num_inliers=5 + i, inlier_ratio=(5 + i) / 40, reference=ref))
        elif i == 5:
            frames.append(FlightFrame(stamp, "OUTSIDE_MAP", "prior outside the map", reference=ref))
        elif i == 9:
            frames.append(FlightFrame(stamp, DROPPED, "never processed", reference=ref))
        else:
            angle = np.radians(37.0 * i)
            err = 0.5 * radii[fix_i] * np.array([np.cos(angle), np.sin(angle)])
            fix_i += 1
            fix = Pose(ref.position + [err[0], err[1], 0.3], _pose(0, 0, 15.0 * i + 1.0).quaternion)
            frames.append(FlightFrame(stamp, "OK", "", fix=fix, covariance=cov,
                                      lat_lon_alt=np.array([47.0 + i * 1e-5, 8.0, 520.0]), num_matches=120,
                                      num_inliers=80, inlier_ratio=80 / 120, reprojection_rmse_px=0.8,
                                      latency_ms=700.0 + 10 * i, reference=ref))
    return Flight(tuple(frames), "ground truth", GATES, config={"mode": "baseline", "covis": {"top_k": 768}},
                  provenance={"commit": "abc1234", "machine": "x86_64, 2 cores", "utc": "2026-12-16 10:00:00",
                              "models": [{"role": "detector", "name": "aliked-n16", "file": "/m/a.onnx",
                                          "sha256": "0123456789abcdef0123"}]},
                  sources={"input bag": "/in", "output bag": "/out"})


def test_tum_round_trip_keeps_stamps_exactly_and_positions_to_a_millimetre(tmp_path):
    flight = synthetic_flight()
    poses = [(f.stamp_ns, f.fix) for f in flight.fixes]
    back = read_tum(write_tum(tmp_path / "fixes.tum", poses))
    assert back.stamps_ns.tolist() == [s for s, _ in poses]  # nanoseconds survive: no float seconds
    np.testing.assert_allclose(back.positions, [p.position for _, p in poses], atol=1e-3)
    for q_back, (_, p) in zip(back.quaternions, poses):
        np.testing.assert_allclose(quaternion_to_matrix(q_back), quaternion_to_matrix(p.quaternion), atol=1e-8)


def test_tum_reader_names_a_bad_line(tmp_path):
    path = tmp_path / "bad.tum"
    path.write_text("# header\n1.0 1 2 3 0 0 0 1\n2.0 1 2 3\n")
    with pytest.raises(ValueError, match=r"bad.tum:3: expected 8 fields"):
        read_tum(path)


def test_kitti_files_pair_each_fix_with_its_reference(tmp_path):
    flight = synthetic_flight()
    fixes, ref, times = write_kitti(tmp_path, flight)
    F, R = read_kitti(fixes), read_kitti(ref)
    paired = [f for f in flight.frames if f.fix is not None and f.reference is not None]
    assert F.shape == R.shape == (len(paired), 3, 4)
    assert len(times.read_text().split()) == len(paired)
    for T_fix, T_ref, f in zip(F, R, paired):
        np.testing.assert_allclose(T_fix[:, 3], f.fix.position, atol=1e-6)
        np.testing.assert_allclose(T_ref[:, 3], f.reference.position, atol=1e-6)
        np.testing.assert_allclose(T_fix[:, :3] @ T_fix[:, :3].T, np.eye(3), atol=1e-8)
        np.testing.assert_allclose(T_fix[:, :3], quaternion_to_matrix(f.fix.quaternion), atol=1e-8)


def test_csv_has_a_row_per_frame_with_its_status_and_reason(tmp_path):
    flight = synthetic_flight()
    with open(write_frames_csv(tmp_path / "frames.csv", flight)) as handle:
        rows = list(csv.DictReader(handle))
    assert tuple(rows[0]) == CSV_COLUMNS
    assert [r["status"] for r in rows] == [f.status for f in flight.frames]
    assert [r["reason"] for r in rows] == [f.reason for f in flight.frames]
    for r, f in zip(rows, flight.frames):
        assert (r["x_m"] != "") == f.success and (r["latitude_deg"] != "") == f.success
        if f.success:
            assert float(r["var_x"]) == pytest.approx(f.covariance[0, 0])
            assert float(r["error_m"]) == pytest.approx(f.error_m, abs=1e-4)
            assert float(r["latency_ms"]) == pytest.approx(f.latency_ms)


def test_consistency_counts_errors_inside_the_sigma_ellipses():
    flight = synthetic_flight()
    c = consistency(flight)
    # whitened radii: 0.5 x4, 1.5 x2, 3.0 x2 -> inside 1 sigma 4/8, inside 2 sigma 6/8
    assert c.frames == 8
    assert c.within_1sigma == pytest.approx(50.0)
    assert c.within_2sigma == pytest.approx(75.0)
    assert c.mean_nees == pytest.approx((4 * 0.25 + 2 * 2.25 + 2 * 9.0) / 8)


def test_summary_and_status_table_count_every_frame():
    flight = synthetic_flight()
    s = summarize_flight(flight)
    assert (s.frames, s.fixes, s.dropped) == (12, 8, 1)
    # errors 0.5 * radius: 0.25, 0.75 and 1.5 m; T@1 counts 6 of 12 frames
    assert s.t1 == pytest.approx(50.0) and s.t3 == pytest.approx(100.0 * 8 / 12)
    table = {r.status: r for r in status_table(flight)}
    assert table["OK"].count == 8 and table["REJECTED_INLIERS"].count == 2 and table[DROPPED].count == 1
    assert set(table["REJECTED_INLIERS"].reasons) == {"8 inliers < min_inliers=12", "12 inliers < min_inliers=12"}


def test_the_report_is_self_contained_and_lists_every_failed_frame(tmp_path):
    flight = synthetic_flight()
    files = write_report(flight, tmp_path / "report", tum=True, kitti=True)
    for name in FIGURES:
        png = files.figures[name].read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000, name
    page = files.html.read_text()
    assert not re.search(r"(src|href)=\"(?!data:)", page), "a reference to an outside file"
    assert "http://" not in page and "https://" not in page
    assert page.count("data:image/png;base64,") == len(FIGURES)
    for f in flight.frames:
        if not f.success:
            assert html.escape(f.reason) in page and f.status in page
    assert "abc1234" in page and "aliked-n16" in page and "top_k: 768" in page
    assert {p.name for p in files.trajectories} == {"fixes.tum", "reference.tum", "fixes.kitti",
                                                    "reference.kitti", "times.txt"}


def test_a_flight_without_fixes_still_reports(tmp_path):
    frames = tuple(FlightFrame(T0 + i, "NO_PRIOR", "no prior") for i in range(3))
    files = write_report(Flight(frames, "none", GATES), tmp_path)
    assert "NO_PRIOR" in files.html.read_text() and files.csv.read_text().count("NO_PRIOR") == 3


@pytest.mark.browser
def test_the_browser_check_catches_a_figure_that_does_not_decode(tmp_path):
    flight = synthetic_flight()
    files = write_report(flight, tmp_path)
    broken = files.html.read_text().replace("data:image/png;base64,", "data:image/png;base64,AAAA", 1)
    bad = tmp_path / "broken.html"
    bad.write_text(broken)
    console, _ = chromium_console(bad, tmp_path)
    assert any("figure did not decode: trajectory" in line for line in console), console
    console, image = chromium_console(files.html, tmp_path)
    assert console == []
    assert image.std() > 20.0


def test_the_figures_png_bytes_are_the_inlined_ones(tmp_path):
    flight = synthetic_flight()
    files = write_report(flight, tmp_path)
    page = files.html.read_text()
    for name in FIGURES:
        assert base64.b64encode(files.figures[name].read_bytes()).decode() in page
    assert render_html(flight, files.figures) == page

"""config/flight_stacks/ardupilot_gps_denied.parm against ArduPilot's own declarations:
libraries/AP_NavEKF/AP_NavEKF_Source.cpp (commit 8b65b877ff9b105b5efb7fc57d40ee4b92e11a33:
the EK3_SRCn_* values, their defaults and pre_arm_check) and
libraries/AP_VisualOdom/AP_VisualOdom.cpp (commit 2ebd1127ac11b2a2b02dfabeb9f9e9318170af46:
the VISO_* values and ranges). The test follows pre_arm_check: the set must need no GPS
and must need the external navigation it is for."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PARM = ROOT / "config" / "flight_stacks" / "ardupilot_gps_denied.parm"

NONE, BARO, RANGEFINDER, GPS, BEACON, OPTFLOW, EXTNAV, WHEEL_ENCODER, GSF = 0, 1, 2, 3, 4, 5, 6, 7, 8
EK3_SRC1 = {  # name: (@Values, the default of source set 1)
    "EK3_SRC1_POSXY": ({NONE, GPS, BEACON, EXTNAV}, GPS),
    "EK3_SRC1_VELXY": ({NONE, GPS, BEACON, OPTFLOW, EXTNAV, WHEEL_ENCODER}, GPS),
    "EK3_SRC1_POSZ": ({NONE, BARO, RANGEFINDER, GPS, BEACON, EXTNAV}, BARO),
    "EK3_SRC1_VELZ": ({NONE, GPS, BEACON, EXTNAV}, GPS),
    "EK3_SRC1_YAW": ({0, 1, 2, 3, 6, 8}, 1),  # None, Compass, GPS, GPS with compass fallback, ExternalNav, GSF
}
VISO = {  # name: (@Values or @Range, default)
    "VISO_TYPE": ({0, 1, 2, 3}, 0),  # None, MAVLink, IntelT265, VOXL
    "VISO_DELAY_MS": ((0, 250), 10),
    "VISO_POS_X": ((-5, 5), 0), "VISO_POS_Y": ((-5, 5), 0), "VISO_POS_Z": ((-5, 5), 0),
}
YAW_GPS, YAW_GPS_COMPASS_FALLBACK, YAW_EXTNAV, YAW_GSF = 2, 3, 6, 8


def _parm(path: Path) -> dict[str, float]:
    values = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, value = re.split(r"[\s,]+", line)
            values[name] = float(value)
    return values


def _required(v: dict[str, float]) -> set[str]:
    """The sensors pre_arm_check requires of source set 1, or raises naming the value it refuses."""
    required = set()
    posxy, velxy, posz, velz, yaw = (v[f"EK3_SRC1_{k}"] for k in ("POSXY", "VELXY", "POSZ", "VELZ", "YAW"))
    assert posxy in (NONE, GPS, BEACON, EXTNAV), "Check EK3_SRC1_POSXY"
    assert velxy in (NONE, GPS, OPTFLOW, EXTNAV, WHEEL_ENCODER), "Check EK3_SRC1_VELXY"
    assert posz in (BARO, RANGEFINDER, GPS, BEACON, EXTNAV), "Check EK3_SRC1_POSZ"
    assert velz in (NONE, GPS, EXTNAV), "Check EK3_SRC1_VELZ"
    names = {GPS: "gps", BEACON: "beacon", EXTNAV: "visualodom", OPTFLOW: "optflow", WHEEL_ENCODER: "wheelencoder",
             BARO: "baro", RANGEFINDER: "rangefinder"}
    required |= {names[s] for s in (posxy, velxy, posz, velz) if s != NONE}
    required |= {YAW_GPS_COMPASS_FALLBACK: {"compass"}, YAW_EXTNAV: {"visualodom"}, YAW_GSF: {"gps"}}.get(yaw, set())
    return required


def _effective(values: dict[str, float]) -> dict[str, float]:
    """ArduPilot's defaults overlaid with ``values``."""
    return {**{k: d for k, (_, d) in {**EK3_SRC1, **VISO}.items()}, **values}


def test_every_value_is_one_ardupilot_declares():
    values = _parm(PARM)
    assert set(values) <= set(EK3_SRC1) | set(VISO), set(values) - set(EK3_SRC1) - set(VISO)
    for name, value in values.items():
        allowed, _ = {**EK3_SRC1, **VISO}[name]
        if isinstance(allowed, set):
            assert value in allowed, (name, value)
        else:
            assert allowed[0] <= value <= allowed[1], (name, value, allowed)


def test_the_set_flies_without_gps_on_external_navigation():
    values = _effective(_parm(PARM))
    required = _required(values)
    assert "gps" not in required, required  # the default EK3_SRC1_VELZ 3 (GPS) would require it
    assert "visualodom" in required and values["VISO_TYPE"] == 1  # VISION_POSITION_ESTIMATE over MAVLink
    assert values["EK3_SRC1_POSXY"] == EXTNAV


def test_the_integration_page_gives_the_files_values():
    page = (ROOT / "docs" / "integration.md").read_text()
    values = _parm(PARM)
    quoted = {m.group(1): float(m.group(2)) for m in re.finditer(r"`((?:EK3_SRC\d_|VISO_)[A-Z_]+) = (-?[\d.]+)`",
                                                                  page)}
    assert quoted, "docs/integration.md quotes no ArduPilot value"
    assert {k: v for k, v in quoted.items() if values.get(k) != v} == {}
    assert "config/flight_stacks/ardupilot_gps_denied.parm" in page

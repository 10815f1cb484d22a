#!/usr/bin/env bash
# Builds the interface packages under msg_defs/ (deco_msgs, and the px4_msgs subset: v1.16
# and release/1.18's AuxGlobalPosition) with ament_cmake + rosidl from the ros-jazzy wheels
# into a venv.
# Usage: msg_defs/build.sh VENV. Called by `make msgs`, which keys a stamp on
# msg_defs/ so a second run is a no-op. The wheels need three workarounds (below);
# docs/integration.md shows the build for a ROS workspace.
set -euo pipefail
VENV="$(cd "${1:?usage: build.sh VENV}" && pwd)"
HERE="$(cd "$(dirname "$0")" && pwd)"
PY="$VENV/bin/python"

# The wheels' CMake exports name the manylinux build interpreter's include dirs:
# point them at this interpreter's (idempotent: the old path no longer occurs after).
PY_INC="$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
NP_INC="$("$PY" -c 'import numpy; print(numpy.get_include())')"
{ grep -rlE '/opt/python/cp3[0-9]+-cp3[0-9]+' "$VENV/share" --include='*.cmake' || true; } | while read -r f; do
  sed -i -E \
    -e "s#/opt/python/cp3[0-9]+-cp3[0-9]+/lib/python3\.[0-9]+/site-packages/numpy/(_core|core)/include#${NP_INC}#g" \
    -e "s#/opt/python/cp3[0-9]+-cp3[0-9]+/include/python3\.[0-9]+#${PY_INC}#g" "$f"
done

build_package() {
  local pkg="$1" build="$VENV/.deco-msgs-build-$1"
  rm -rf "$build"
  # Without AMENT_PREFIX_PATH rosidl finds no typesupport ("No 'rosidl_typesupport_c' found").
  AMENT_PREFIX_PATH="$VENV" PATH="$VENV/bin:$PATH" cmake -S "$HERE/$pkg" -B "$build" -G Ninja \
    -DCMAKE_PREFIX_PATH="$VENV" -DCMAKE_INSTALL_PREFIX="$VENV" \
    -DPython3_EXECUTABLE="$PY" -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release > "$build.log" 2>&1 \
    || { tail -40 "$build.log" >&2; exit 1; }
  AMENT_PREFIX_PATH="$VENV" PATH="$VENV/bin:$PATH" cmake --build "$build" --target install >> "$build.log" 2>&1 \
    || { tail -40 "$build.log" >&2; exit 1; }
  rm -rf "$build" "$build.log"
}

build_package deco_msgs
build_package px4_msgs
"$PY" -c 'from deco_msgs.msg import LocalizationStatus; LocalizationStatus()' \
  || { echo "deco_msgs built but does not import" >&2; exit 1; }
"$PY" -c 'from px4_msgs.msg import AuxGlobalPosition, VehicleAttitude, VehicleGlobalPosition, VehicleOdometry; AuxGlobalPosition()' \
  || { echo "px4_msgs built but does not import" >&2; exit 1; }
echo "deco_msgs and px4_msgs installed into $VENV"

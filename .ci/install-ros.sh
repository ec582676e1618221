#!/usr/bin/env bash
# Install what palpate's robot and session extras need on a Debian 12 (bookworm) CI machine:
#   - ROS 1 (rospy, rosmaster, rostopic, genpy, std/geometry messages) from Debian, for the
#     dVRK adapter and its tests against a local master;
#   - a .pth file that makes /usr/lib/python3/dist-packages visible in the virtual
#     environment AFTER its site-packages (never PYTHONPATH, which would shadow the venv);
#   - pyarrow for Parquet export.
# Usage: .ci/install-ros.sh [VENV]      (default: $VIRTUAL_ENV, else ./.venv; created if missing)
# Idempotent: re-running changes nothing once everything is in place.
set -euo pipefail

VENV="${1:-${VIRTUAL_ENV:-$(pwd)/.venv}}"
PY="$VENV/bin/python"
PKGS=(python3-rospy python3-rosmaster python3-rostopic python3-genpy python3-std-msgs python3-geometry-msgs)

SUDO=""
if [ "$(id -u)" != "0" ]; then SUDO="sudo"; fi

missing=()
for p in "${PKGS[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ "${#missing[@]}" -gt 0 ]; then
  for i in 1 2 3; do
    if $SUDO apt-get update -q; then break; fi
    echo "apt-get update failed (try $i); retrying in 10 s" >&2; sleep 10
  done
  for i in 1 2 3; do
    if DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"; then break; fi
    if [ "$i" = 3 ]; then echo "apt-get install failed: ${missing[*]}" >&2; exit 1; fi
    echo "apt-get install failed (try $i); retrying in 10 s" >&2; sleep 10
  done
fi

if [ ! -x "$PY" ]; then
  # .ci/run calls this before it makes the venv: make it now (python3 -m venv on an
  # existing venv later keeps what is installed here).
  echo "creating the virtual environment $VENV"
  python3 -m venv "$VENV"
fi
SITE="$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
PTH="$SITE/palpate-ros-dist-packages.pth"
if [ ! -f "$PTH" ] || [ "$(cat "$PTH")" != "/usr/lib/python3/dist-packages" ]; then
  echo "/usr/lib/python3/dist-packages" > "$PTH"
fi

if ! "$PY" -c 'import pyarrow' 2>/dev/null; then
  "$PY" -m pip install --timeout 60 --retries 3 "pyarrow>=14"
fi

ROS_MASTER_URI=http://127.0.0.1:11311 ROS_HOSTNAME=127.0.0.1 "$PY" -c \
  'import rospy, rosgraph, genpy, std_msgs.msg, geometry_msgs.msg, pyarrow; print("ROS 1 and pyarrow importable in", __import__("sys").prefix)'
command -v rosmaster >/dev/null || { echo "rosmaster not on PATH" >&2; exit 1; }

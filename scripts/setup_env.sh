#!/usr/bin/env bash
# Create or update .venv in the repository root (idempotent) with the pinned dependencies and fso_ros.
# Sourced by run.sh and test.sh. Needs only python3 (3.11) and pip.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
python="${PYTHON:-python3}"
stamp=".venv/.fso_setup_stamp"
want="$(cat requirements.txt setup.py setup.cfg package.xml | sha256sum | cut -d' ' -f1)"
if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv with $($python --version 2>&1)"
  "$python" -m venv .venv
fi
if [ "$(cat "$stamp" 2>/dev/null || true)" != "$want" ]; then
  echo "[setup] installing pinned dependencies into .venv (first run takes about a minute)"
  .venv/bin/python -m pip install --quiet --disable-pip-version-check --upgrade pip
  .venv/bin/python -m pip install --quiet --disable-pip-version-check -r requirements.txt
  .venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
  echo "$want" > "$stamp"
fi
# The package's bytecode, as pip writes it for an installed package (an editable install's sources are
# compiled on import instead, on every import when PYTHONDONTWRITEBYTECODE is set: 25-50 ms of each node's
# and command's start, bench/bench_design.py); compileall skips what is current.
.venv/bin/python -m compileall -q fso_ros > /dev/null || true
# DDS discovery must never leave this machine; every process started from here inherits this.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
export PATH="$repo/.venv/bin:$PATH"

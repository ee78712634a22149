#!/usr/bin/env bash
# Set up .venv (idempotent) and run the whole test suite.
# The tests run in FSO_TEST_WORKERS pytest-xdist worker processes (default 3 on 2 cores: most of the slow tests wait
# for ROS discovery and sample clocks, not for a core). Work units: see test/conftest.py (a module with
# module- or session-scoped fixtures runs on one worker; tests marked `exclusive` run alone).
# `./test.sh -n 0` runs in this one process (e.g. with --pdb); further arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")"
source scripts/setup_env.sh
exec .venv/bin/python -m pytest -q -n "${FSO_TEST_WORKERS:-3}" --dist loadgroup test "$@"

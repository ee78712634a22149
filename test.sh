#!/usr/bin/env bash
# Set up .venv (idempotent) and run the whole test suite.
# FSO_TEST_WORKERS=N runs the tests in N pytest-xdist worker processes (work units: test/conftest.py; a module
# with module- or session-scoped fixtures runs on one worker, tests marked `exclusive` run alone). The default, 0,
# runs them in this one process: on the 2-core machine the suite is measured on, 3 workers took as long as one
# (683 s vs 678 s), so parallel runs only pay on more cores. The 25 slowest tests are listed at the end (where the
# suite's time goes). Further arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")"
source scripts/setup_env.sh
exec .venv/bin/python -m pytest -q --durations=25 -n "${FSO_TEST_WORKERS:-0}" --dist loadgroup test "$@"

#!/usr/bin/env bash
# Set up .venv (idempotent) and run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")"
source scripts/setup_env.sh
exec .venv/bin/python -m pytest -q test "$@"

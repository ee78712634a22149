#!/usr/bin/env bash
# Set up .venv (idempotent) and run the main job: design the H-infinity controller for the paper scenario
# and simulate it open and closed loop.
set -euo pipefail
cd "$(dirname "$0")"
source scripts/setup_env.sh
fso design --params config/paper.yaml
fso simulate --params config/paper.yaml --open-loop
fso simulate --params config/paper.yaml

#!/usr/bin/env bash
# Set up .venv (idempotent) and run the main job: the paper scenario through the node graph (lockstep, open
# loop, closed loop with the synthesised K, closed loop with the paper's K), recorded to MCAP bags, analysed,
# and reported claim by claim in out/reproduction/REPRODUCTION.md (plus reproduction.json and figures/).
set -euo pipefail
cd "$(dirname "$0")"
source scripts/setup_env.sh
out="${1:-out/reproduction}"
if [ -d "$out" ] && [ -n "$(ls -A "$out" 2>/dev/null)" ]; then
  out="$out-$(date +%Y%m%d-%H%M%S)"
fi
fso design --params config/paper.yaml
fso reproduce --params config/paper.yaml --out "$out"

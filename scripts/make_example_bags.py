"""Regenerate the example bags under bags/ and the analysis output next to them.

    .venv/bin/python scripts/make_example_bags.py [--steps 3000]

Runs the paper scenario through the node graph (lockstep, seed 1) open and closed loop with the recorder,
then writes bags/<name>.analysis.json for each and bags/comparison.json (`fso analyze open closed --json`).
test/test_example_bags.py checks that `fso analyze` still reproduces these files.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from fso_ros.analysis import analyze_bag, compare  # noqa: E402
from fso_ros.cliutil import jsonable as _jsonable  # noqa: E402
from fso_ros.launch import LaunchOptions, launch  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=3000)
    args = parser.parse_args()
    bags = REPO / "bags"
    bags.mkdir(exist_ok=True)
    results = {}
    for name, open_loop in (("paper_open", True), ("paper_closed", False)):
        target = bags / name
        if target.exists():
            shutil.rmtree(target)
        run_dir = REPO / "runs" / f"example_{name}"
        launch(LaunchOptions(params=REPO / "config" / "paper.yaml", steps=args.steps, seed=1, open_loop=open_loop,
                             bag=target, run_dir=run_dir))
        results[name] = analyze_bag(Path("bags") / name) if Path.cwd() == REPO else analyze_bag(target)
        (bags / f"{name}.analysis.json").write_text(json.dumps(_jsonable(results[name]), indent=1) + "\n")
    comparison = compare(results["paper_open"], results["paper_closed"])
    (bags / "comparison.json").write_text(json.dumps(_jsonable(comparison), indent=1) + "\n")
    print(f"wrote {', '.join(str(p.relative_to(REPO)) for p in sorted(bags.iterdir()))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

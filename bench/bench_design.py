"""Full `fso design` time warm (Clarabel; SCS and CVXOPT where installed, as ratios), in one run.

"Full" = load the parameter file, build the plant (with the Lipschitz bound H), solve the joint LMI and run
the independent verification: what `fso design` does after the imports.
"""

from __future__ import annotations

import argparse
import statistics
import time

from _common import REPO, emit, machine

from fso_ros.config import load_scenario
from fso_ros.models.plant import augmented_plant
from fso_ros.synthesis import synthesize


def design_time(solver: str, repeats: int) -> dict[str, float]:
    params = REPO / "config" / "paper.yaml"
    times = []
    epsilon = float("nan")
    for i in range(repeats + 1):
        t0 = time.perf_counter()
        scenario = load_scenario(params)
        result = synthesize(augmented_plant(scenario), solver, verify_result=(solver == "CLARABEL"))
        elapsed = time.perf_counter() - t0
        epsilon = result.epsilon
        if i:  # the first call builds the cvxpy problem: cold
            times.append(elapsed)
    return {"median_ms": 1e3 * statistics.median(times), "min_ms": 1e3 * min(times), "epsilon": epsilon}


def run(repeats: int = 20) -> dict[str, object]:
    import cvxpy as cp

    out: dict[str, object] = {"machine": machine(), "goal_ms": 50.0}
    base = design_time("CLARABEL", repeats)
    out["CLARABEL"] = base
    for solver in ("SCS", "CVXOPT"):
        if solver in cp.installed_solvers():
            r = design_time(solver, max(3, repeats // 4))
            r["ratio_to_clarabel"] = r["median_ms"] / base["median_ms"]
            r["epsilon_rel_diff"] = abs(r["epsilon"] - base["epsilon"]) / base["epsilon"]
            out[solver] = r
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--json", action="store_true")
    a = parser.parse_args()
    emit(run(a.repeats), a.json)

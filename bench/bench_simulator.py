"""Reference-simulator throughput: 1000 runs x 10,000 steps, against a plain Python loop, in one run.

The plain loop steps one run at a time with the scalar step functions (math, no numpy), the fastest
non-vectorised way; its rate is measured on fewer runs (it scales linearly).
"""

from __future__ import annotations

import argparse
import time

from _common import REPO, emit, machine

from fso_ros import noise
from fso_ros.config import load_scenario
from fso_ros.models.channel import step_scalar
from fso_ros.simulation import simulate


def plain_loop(scenario, K, runs: int, steps: int) -> float:
    ch, ap = scenario.channel, scenario.aperture
    t0 = time.perf_counter()
    for j in range(runs):
        g_p = noise.stream(1, noise.CHANNEL_STREAM, j)
        g_l = noise.stream(1, noise.APERTURE_STREAM, j)
        x_p, x_l = ch.operating_point, 0.0
        for _ in range(steps):
            u = -(K[0] * (x_p - ch.operating_point) + K[1] * x_l)
            x_p = step_scalar(x_p, u, g_p.standard_normal(), ch)
            x_l = ap.a_l * x_l + ap.r_l * g_l.standard_normal()
    return runs * steps / (time.perf_counter() - t0)


def run(runs: int = 1000, steps: int = 10000) -> dict[str, object]:
    out: dict[str, object] = {"machine": machine(), "runs": runs, "steps": steps, "goal_msteps_per_s": 20.0,
                              "goal_ratio": 50.0}
    base = load_scenario(REPO / "config" / "paper.yaml")
    for scheme in ("explicit", "implicit"):
        scenario = base.with_values(**{"channel.scheme": scheme})
        result = simulate(scenario, steps=steps, runs=runs)
        K = result.K or [0.0, 0.0]
        plain = plain_loop(scenario, K, runs=20, steps=steps)
        out[scheme] = {"vectorised_msteps_per_s": result.sample_steps_per_s / 1e6, "time_s": result.time_s,
                       "plain_loop_msteps_per_s": plain / 1e6, "ratio": result.sample_steps_per_s / plain}
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=10000)
    parser.add_argument("--json", action="store_true")
    a = parser.parse_args()
    emit(run(a.runs, a.steps), a.json)

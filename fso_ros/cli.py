"""The ``fso`` command-line tool.

Sub-commands: ``design``, ``simulate``, ``launch``, ``analyze``, ``replay``, ``bag``,
``reproduce``, ``bench``. Every deliberate error prints one line ``fso: error: ...``
on stderr and exits with the error's code (2 parameters, 3 synthesis, 4 simulation,
5 bags, 6 ROS graph).
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any, Sequence

import numpy as np

from fso_ros import analysis, bench_cli, launch, link_cli, reproduce, sweep
from fso_ros.bag import cli as bag_cli
from fso_ros.cliutil import OneLineArgumentParser, print_json, scenario_from_args
from fso_ros.errors import FsoError, ParameterError

#: The modules that add sub-commands (each has ``register(subparsers)``), in ``fso --help`` order.
COMMAND_MODULES = (launch, analysis, bag_cli, reproduce, bench_cli, link_cli, sweep)


def _gain_json(made: Any) -> dict[str, Any]:
    r = made.certificate
    return {"K": made.K.ravel().tolist(), "epsilon": r.epsilon, "delta": r.delta, "status": r.status,
            "solver": r.solver, "verification": r.verification.as_dict(),
            "delay_margin_steps": made.delay_margin_steps, "predicted_var": made.predicted_var,
            "source": made.source}


def cmd_design(args: argparse.Namespace) -> int:
    from fso_ros.design import design
    from fso_ros.synthesis import synthesize_line_search

    start = time.perf_counter()
    scenario = scenario_from_args(args)
    made = design(scenario, args.solver)
    plant, result, aware = made.plant, made.min_epsilon.certificate, made.delay_aware_gain
    elapsed = time.perf_counter() - start
    out: dict[str, Any] = {
        # the minimum-epsilon gain of Theorem 1 on the delay-augmented plant (L = 0: the paper's plant)
        "epsilon": result.epsilon, "K": result.K.ravel().tolist(), "delta": result.delta,
        "status": result.status, "solver": result.solver, "source": made.min_epsilon.source, **plant.as_dict(),
        "region": plant.region.as_dict(), "operating_point": [plant.x_star, 0.0],
        "verification": result.verification.as_dict(),
        "latency_steps": made.latency_steps, "state_order": made.state_order,
        "delay_margin_steps": made.min_epsilon.delay_margin_steps, "predicted_var": made.min_epsilon.predicted_var,
        "reference_var": made.reference_var,
        "delay_aware": {**_gain_json(made.delay_aware), "K_x": aware.K_x.ravel().tolist(), "lq_rho": aware.rho,
                        "extra_latency_var": aware.extra_latency_var,
                        "delay_margin_target": scenario.delay_margin_target,
                        "extra_latency_variance_factor": scenario.extra_latency_variance_factor},
        "gain_source": scenario.gain_source, "time_s": elapsed,
    }
    if args.cross_check:
        check = synthesize_line_search(made.plant_z, args.solver or scenario.solver)
        out["line_search"] = {"epsilon": check.epsilon, "K": check.K.ravel().tolist(), "delta": check.delta,
                              "epsilon_relative_difference": abs(check.epsilon - result.epsilon) / result.epsilon}
    if args.json:
        print_json(out)
        return 0
    v = result.verification
    L = made.latency_steps
    print(f"H-infinity state feedback (Theorem 1, corrected joint LMI, solver {result.solver}); feedback latency "
          f"{L} sample(s), state z = ({', '.join(made.state_order)})")
    print(f"  min_epsilon:  epsilon = {result.epsilon:.6g}   K = {np.array2string(result.K.ravel(), precision=6)}   "
          f"delta = {result.delta:.6g}")
    print(f"    verification: max eig(LMI (20)) = {v.lmi_max_eigenvalue:.3g}, scaled Hinf norm = "
          f"{v.scaled_hinf_norm:.8f} (<= 1), rho(A-BK) = {v.closed_loop_spectral_radius:.6g}, "
          f"||C(zI-A+BK)^-1 R||inf = {v.closed_loop_hinf_norm:.6g}")
    print(f"    delay margin {made.min_epsilon.delay_margin_steps} sample(s), predicted var(y) "
          f"{made.min_epsilon.predicted_var:.5g} mm^2 (reference {made.reference_var:.5g})")
    da = made.delay_aware.certificate
    print(f"  delay_aware:  epsilon = {da.epsilon:.6g} (certified)   K = "
          f"{np.array2string(made.delay_aware.K.ravel(), precision=6)}")
    print(f"    predictor on K_x = {np.array2string(aware.K_x.ravel(), precision=6)} (LQ, rho = {aware.rho:.4g}); "
          f"scaled Hinf norm = {da.verification.scaled_hinf_norm:.8f} (<= 1), max eig(LMI (20)) = "
          f"{da.verification.lmi_max_eigenvalue:.3g}")
    print(f"    delay margin {made.delay_aware.delay_margin_steps} sample(s), predicted var(y) "
          f"{made.delay_aware.predicted_var:.5g} mm^2 ({made.delay_aware.predicted_var / made.reference_var:.3f} x "
          f"reference), with one unknown extra sample {aware.extra_latency_var:.5g} mm^2")
    print(f"  H = {plant.H.ravel().tolist()} on region |x^p - x*| <= {plant.region.p:g} mm "
          f"(x* = {plant.x_star:.6g} mm); control.gain_source = {scenario.gain_source}")
    if "line_search" in out:
        print(f"  cross-check (paper's six-block LMI, line search over delta): epsilon = "
              f"{out['line_search']['epsilon']:.6g}")
    if "cache" in (made.min_epsilon.source, made.delay_aware.source):
        print("  from the design cache (both certificates re-verified now with numpy; optimality is not re-proved; "
              "fso --design-cache off designs afresh)")
    print(f"  time {elapsed * 1e3:.1f} ms")
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from fso_ros.simulation import simulate, write_csv

    scenario = scenario_from_args(args)
    if args.csv and args.runs != 1:
        raise ParameterError(f"--csv writes one run; got --runs {args.runs}")
    check_simulate_arguments(args, scenario.steps)
    result = simulate(scenario, steps=args.steps, runs=args.runs, seed=args.seed,
                      open_loop=True if args.open_loop else None, record=bool(args.csv))
    if args.csv:
        write_csv(result, args.csv)
    out = result.as_dict()
    if args.json:
        print_json(out)
    else:
        pe = result.pointing_error
        print(f"{result.loop}-loop simulation: {result.runs} run(s) x {result.steps} steps, seed {result.seed}, "
              f"dt {result.dt:g} s" + (f", {scenario.gain_source} K = {result.K}" if result.K else ""))
        print(f"  pointing error [mm]: mean {pe['mean']:.6g}, var {pe['var']:.6g}, std {pe['std']:.6g}, "
              f"range [{pe['min']:.4g}, {pe['max']:.4g}]")
        cl = result.channel_log_state
        print(f"  ln(x^p/I0): mean {cl['mean']:.6g} (open-loop theory {result.theory['mean']:.6g}), var {cl['var']:.6g} "
              f"(theory {result.theory['var']:.6g}, drift '{result.theory['drift']}')")
        print(f"  outside the region of H: {100 * result.left_region_fraction:.3f} % of samples")
        print(f"  {result.sample_steps_per_s / 1e6:.2f} million sample-steps/s ({result.time_s:.2f} s)")
        if args.csv:
            print(f"  wrote {args.csv}")
    return 0


def check_simulate_arguments(args: argparse.Namespace, scenario_steps: int) -> None:
    """Bound the work and the output of ``fso simulate`` before it starts (exit 2, naming the limit)."""
    from fso_ros.argcheck import check_integer, check_output_file
    from fso_ros.config import PARAMETERS
    from fso_ros.simulation import MAX_RECORDED_STEPS, MAX_RUNS, MAX_SAMPLE_STEPS

    steps_spec = PARAMETERS["run.steps"]
    if args.steps is not None:
        check_integer(args.steps, "--steps", int(steps_spec.low or 1), int(steps_spec.high or 1))
    if args.seed is not None:
        check_integer(args.seed, "--seed", int(PARAMETERS["run.seed"].low or 0), int(PARAMETERS["run.seed"].high or 0))
    check_integer(args.runs, "--runs", 1, MAX_RUNS)  # each run holds ~41 KB while it runs
    steps = scenario_steps if args.steps is None else args.steps
    if steps * args.runs > MAX_SAMPLE_STEPS:
        raise ParameterError(f"--steps {steps} x --runs {args.runs} = {steps * args.runs:.3g} sample-steps is over the "
                             f"limit of {MAX_SAMPLE_STEPS:.0e} (about 17 minutes at 10 M sample-steps/s)")
    if args.csv:
        if steps > MAX_RECORDED_STEPS:
            raise ParameterError(f"--csv with --steps {steps}: at most {MAX_RECORDED_STEPS} steps can be recorded "
                                 f"(a CSV of about {MAX_RECORDED_STEPS * 110 / 1e6:.0f} MB, 48 bytes of memory a step)")
        check_output_file(args.csv, "--csv")


def cmd_params(args: argparse.Namespace) -> int:
    from fso_ros.config import PARAMETERS, parameter_table_markdown

    if args.json:
        print_json({name: {"type": spec.kind, "allowed": spec.range_text(), "default": spec.default,
                           "unit": spec.unit, "description": spec.description, "source": spec.source}
                    for name, spec in PARAMETERS.items()})
    else:
        print(parameter_table_markdown())
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineArgumentParser(prog="fso", description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--design-cache", metavar="DIR|off",
                        help="directory of the certified-design cache (default $FSO_ROS_DESIGN_CACHE, else "
                             "$XDG_CACHE_HOME/fso_ros/designs); 'off' disables it; inherited by launched nodes")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("design", help="synthesise the H-infinity gain of Theorem 1")
    p.add_argument("--params", help="ROS 2 parameters file (default config/paper.yaml)")
    p.add_argument("--solver", choices=("CLARABEL", "SCS", "CVXOPT"), help="override synthesis.solver")
    p.add_argument("--cross-check", action="store_true", help="also solve the paper's six-block LMI over delta")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a scenario parameter, e.g. --set feedback.latency_steps=3")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_design)

    p = sub.add_parser("simulate", help="reference simulation of the loop (in process, vectorised over runs)")
    p.add_argument("--params")
    p.add_argument("--steps", type=int)
    p.add_argument("--runs", type=int, default=1)
    p.add_argument("--seed", type=int)
    p.add_argument("--open-loop", action="store_true")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a scenario parameter, e.g. --set feedback.drop_probability=0.2")
    p.add_argument("--json", action="store_true")
    p.add_argument("--csv", help="write per-step columns of the single run to this CSV file")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("params", help="the table of every scenario parameter: range, default, source")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_params)

    for module in COMMAND_MODULES:
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.design_cache is not None:
        from fso_ros.design_cache import set_cache_dir

        set_cache_dir(args.design_cache)
    try:
        return int(args.func(args))
    except FsoError as exc:
        print(f"fso: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("fso: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into e.g. head
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())

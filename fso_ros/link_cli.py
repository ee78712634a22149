"""``fso link`` and the link-budget options of ``fso analyze`` (issue 15).

The argument handling only: the maths is in :mod:`fso_ros.link_budget`, imported when a command
runs (it pulls in scipy, which the parser of every ``fso`` command should not pay for).
"""

from __future__ import annotations

import argparse
import math
from typing import TYPE_CHECKING, Any

from fso_ros.errors import ParameterError

if TYPE_CHECKING:
    from fso_ros.link_budget import Jitter, Pointing, Turbulence


def _positive(name: str, value: float) -> float:
    from fso_ros.link_budget import _positive as check

    return check(name, value)


def add_turbulence_arguments(p: Any, *, allow_both: bool = False) -> None:
    """``--turbulence`` and its strength options (shared by ``fso link`` and ``fso analyze``)."""
    choices = ("lognormal", "gamma-gamma", "both") if allow_both else ("lognormal", "gamma-gamma")
    p.add_argument("--turbulence", choices=choices,
                   help="fading model (default: implied by the strength option; lognormal for --rytov)")
    p.add_argument("--sigma2", type=float, metavar="S", help="lognormal log-irradiance variance (= 4 x log-amplitude "
                   "variance)")
    p.add_argument("--alpha", type=float, metavar="A", help="gamma-gamma alpha (with --beta)")
    p.add_argument("--beta", type=float, metavar="B", help="gamma-gamma beta (with --alpha)")
    p.add_argument("--rytov", type=float, metavar="R", help="Rytov variance sigma_R^2 (plane wave, Andrews & Phillips)")
    p.add_argument("--pointing", choices=("approx", "exact"), default="approx",
                   help="pointing loss: Farid-Hranilovic approximation (default) or the exact collected fraction")


def turbulence_from_args(args: Any, *, allow_both: bool = False) -> list[tuple[str, Turbulence]]:
    """The fading model(s) the options ask for, as ``(label, Turbulence)``; conflicts are exit 2."""
    from fso_ros.link_budget import Turbulence

    given = [name for name in ("sigma2", "alpha", "beta", "rytov") if getattr(args, name) is not None]
    if not given:
        raise ParameterError("--turbulence needs a strength: give --sigma2, --alpha and --beta, or --rytov")
    if args.rytov is not None and len(given) > 1:
        raise ParameterError("--rytov conflicts with --sigma2/--alpha/--beta: give the Rytov variance or the "
                             "model's own parameters, not both")
    if (args.alpha is None) != (args.beta is None):
        raise ParameterError("--alpha and --beta go together (gamma-gamma): give both")
    model = args.turbulence
    if model is None:
        model = ("both" if args.sigma2 is not None and args.alpha is not None else
                 "gamma-gamma" if args.alpha is not None else "lognormal")
    if model == "both" and not allow_both:
        raise ParameterError("--sigma2 conflicts with --alpha/--beta: one turbulence model at a time")
    if model == "lognormal" and args.alpha is not None:
        raise ParameterError("--alpha/--beta are gamma-gamma parameters; they conflict with --turbulence lognormal")
    if model == "gamma-gamma" and args.sigma2 is not None:
        raise ParameterError("--sigma2 is the lognormal parameter; it conflicts with --turbulence gamma-gamma")
    if model == "both" and args.rytov is None and (args.sigma2 is None or args.alpha is None):
        raise ParameterError("--turbulence both needs --rytov, or --sigma2 together with --alpha and --beta")
    out: list[tuple[str, Turbulence]] = []
    for m in (("lognormal", "gamma-gamma") if model == "both" else (model,)):
        if args.rytov is not None:
            _positive("--rytov", args.rytov)
            t = Turbulence.from_rytov(m, args.rytov)
        elif m == "lognormal":
            t = Turbulence.lognormal(_positive("--sigma2", args.sigma2))
        else:
            t = Turbulence.gamma_gamma(_positive("--alpha", args.alpha), _positive("--beta", args.beta))
        out.append((m, t))
    return out


def _jitter_from_args(args: Any) -> Jitter:
    """The Gaussian jitter of ``--jitter-mean``, ``--jitter-std``, ``--axes`` (exit 2 on bad values)."""
    from fso_ros.link_budget import Jitter

    if args.axes not in (1, 2):
        raise ParameterError(f"--axes {args.axes} must be 1 or 2")
    try:
        stds = tuple(float(v) for v in str(args.jitter_std).split(","))
    except ValueError:
        raise ParameterError(f"--jitter-std {args.jitter_std!r}: expected one or two comma-separated numbers") from None
    if len(stds) > args.axes:
        raise ParameterError(f"--jitter-std has {len(stds)} values for --axes {args.axes}: at most one per axis")
    for v in stds:
        _positive("--jitter-std", v)
    if not math.isfinite(args.jitter_mean):
        raise ParameterError(f"--jitter-mean = {args.jitter_mean!r} must be finite")
    if args.axes == 2 and len(stds) == 1:
        stds = (stds[0], stds[0])  # one value for two axes: the same std on both (Rayleigh/Rician)
    return Jitter(float(args.jitter_mean), stds)


def cmd_link(args: argparse.Namespace) -> int:
    """``fso link``: margin and BER of one channel."""
    from fso_ros.cliutil import print_json
    from fso_ros.link_budget import INDEPENDENCE_NOTE, Pointing, _probability, link_budget

    (label, turbulence), = turbulence_from_args(args)
    p = _probability("--p-outage", args.p_outage)
    pointing = Pointing(_positive("--radius", args.radius), _positive("--waist", args.waist), args.pointing)
    jitter = _jitter_from_args(args)
    result = link_budget(turbulence, pointing, jitter, p)
    out = result.as_dict()
    if args.json:
        print_json(out)
        return 0
    t = out["turbulence"]
    strength = (f"sigma^2 = {t['sigma2']:.4g}" if label == "lognormal" else
                f"alpha = {t['alpha']:.4g}, beta = {t['beta']:.4g}")
    if t["rytov_variance"] is not None:
        strength += f" (Rytov variance {t['rytov_variance']:g})"
    print(f"h = h_a h_p: {label} fading, {strength}, scintillation index {t['scintillation_index']:.4g}")
    print(f"  pointing: {pointing.model}, a = {pointing.radius:g} mm, w = {pointing.waist:g} mm, A0 = "
          f"{pointing.a0:.5g}; jitter {jitter.distribution}, mean {jitter.mean:g} mm, std "
          f"{', '.join(f'{s:g}' for s in jitter.stds)} mm")
    print(f"  outage {p:g}: h_th = {result.h_th:.5g}, margin {result.margin_db:.4f} dB re A0 ({result.method})")
    if result.closed_form_margin_db is not None:
        print(f"    numerical integration: {result.numerical_margin_db:.4f} dB")
    print(f"  mean gain E[h]/A0 = {result.mean_gain_db:.4f} dB")
    snrs = ", ".join(f"BER {k}: {'n/a' if v is None else f'{v:.3f} dB'}" for k, v in result.snr_db_at_ber.items())
    print(f"  OOK, SNR = (eta P A0)^2/N0: {snrs}")
    print(f"  assumption: {INDEPENDENCE_NOTE.split(';')[0]}")
    return 0


def register(sub: Any) -> None:
    """Add ``fso link`` to the ``fso`` parser."""
    from fso_ros.config import PARAMETERS

    p = sub.add_parser("link", help="link budget h = h_a h_p: outage margin and OOK BER with pointing jitter",
                       description="Outage margin (re the on-axis collection A0) and OOK BER of a Gaussian beam on "
                                   "a circular detector under lognormal or gamma-gamma fading and Gaussian jitter.")
    add_turbulence_arguments(p)
    p.add_argument("--jitter-mean", type=float, default=0.0, metavar="M", help="boresight offset on axis 1 [mm]")
    p.add_argument("--jitter-std", default="0.1", metavar="S1[,S2]",
                   help="pointing-error std per axis [mm] (default 0.1; one value on two axes: both)")
    p.add_argument("--axes", type=int, default=1, help="1 (this loop's 1-D error, default) or 2")
    p.add_argument("--waist", type=float, default=float(PARAMETERS["detector.waist"].default), metavar="W",
                   help="beam waist w [mm] (default detector.waist)")
    p.add_argument("--radius", type=float, default=float(PARAMETERS["detector.radius"].default), metavar="A",
                   help="detector radius a [mm] (default detector.radius)")
    p.add_argument("--p-outage", type=float, default=1e-6, metavar="P", help="target outage probability (default 1e-6)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_link)


def add_analyze_arguments(p: Any) -> None:
    """Options of ``fso analyze`` for the link budget (nothing happens unless a strength is given)."""
    add_turbulence_arguments(p, allow_both=True)
    p.add_argument("--params", help="scenario parameter file for detector.radius / detector.waist "
                   "(default config/paper.yaml; the bag does not record them)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a scenario parameter, e.g. --set detector.waist=3")


def analyze_requested(args: Any) -> bool:
    """Whether ``fso analyze`` was asked for the link budget."""
    return any(getattr(args, n, None) is not None for n in ("turbulence", "sigma2", "alpha", "beta", "rytov"))


def check_analyze_arguments(args: Any) -> tuple[list[tuple[str, Turbulence]], Pointing]:
    """Every link-budget option of ``fso analyze``, checked before a bag is read (exit 2)."""
    from fso_ros.cliutil import scenario_from_args
    from fso_ros.link_budget import Pointing

    models = turbulence_from_args(args, allow_both=True)
    scenario = scenario_from_args(args)
    return models, Pointing(scenario.detector_radius, scenario.detector_waist, args.pointing)

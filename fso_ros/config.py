"""Scenario parameters: schema, validation and loading of ROS 2 parameter files.

A scenario file (``config/paper.yaml``) is a ROS 2 parameters file: a ``/**``
section (shared by every node) and optional node sections, each holding
``ros__parameters`` with nested keys (``channel: {sigma2: ...}`` is the parameter
``channel.sigma2``). The same file drives ``fso design``, ``fso simulate`` and the
nodes (``--ros-args --params-file``).

Every parameter is declared once in :data:`PARAMETERS` with its type, allowed
range, unit, description and source (the paper, or an assumption with its
reason). Validation happens before anything starts and raises
:class:`~fso_ros.errors.ParameterError` naming the parameter, the value and the
allowed range.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from fso_ros import topology
from fso_ros.errors import ParameterError
from fso_ros.paramfile import flatten_entries, read_document, shown

#: Largest feedback latency (samples) the controller designs for: the delay-augmented LMI has 2 + L
#: states; at 20 the design takes about 10 s (docs/control.md).
MAX_LATENCY_STEPS = 20

#: Node names whose sections a parameter file may contain, besides ``/**``.
NODE_NAMES = topology.NODE_NAMES


@dataclass(frozen=True)
class ParameterSpec:
    """Declaration of one scenario parameter.

    ``kind`` is one of ``float``, ``int``, ``bool``, ``str``, ``float_array``.
    Numeric ranges are ``[low, high]`` with ``low_open``/``high_open`` marking
    open ends; ``choices`` restricts strings.
    """

    name: str
    kind: str
    default: Any
    description: str
    source: str
    unit: str = ""
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] = ()
    length: int | None = None

    def range_text(self) -> str:
        """Human-readable allowed range, used in error messages and docs."""
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.kind == "bool":
            return "true or false"
        if self.kind == "float_array":
            return f"a list of {self.length} finite numbers"
        lo = "-inf" if self.low is None else f"{self.low:g}"
        hi = "inf" if self.high is None else f"{self.high:g}"
        left = "(" if (self.low is None or self.low_open) else "["
        right = ")" if (self.high is None or self.high_open) else "]"
        kind = "an integer" if self.kind == "int" else "a finite number"
        return f"{kind} in {left}{lo}, {hi}{right}"


def _p(name: str, kind: str, default: Any, description: str, source: str, **kw: Any) -> ParameterSpec:
    return ParameterSpec(name=name, kind=kind, default=default, description=description, source=source, **kw)


#: The scenario schema. Defaults are the paper scenario (``config/paper.yaml``).
PARAMETERS: dict[str, ParameterSpec] = {
    spec.name: spec
    for spec in (
        _p("channel.sigma2", "float", 0.0380, "log-irradiance variance (scintillation index) sigma^2",
           "paper, Sec. 2.2 and 5 (sigma^2 = 0.0380)", low=0.0, high=1.0, low_open=True),
        _p("channel.tau_c", "float", 0.1, "correlation time tau_c of the channel autocorrelation", "paper, Sec. 2.2",
           unit="s", low=0.0, low_open=True),
        _p("channel.I0", "float", 4.0, "no-turbulence irradiance I0, also the nominal beam position",
           "assumption: the paper gives none; 4.0 puts the open-loop beam position at +2..+7 mm "
           "as in Sec. 5.1 (fitted to that range, stated in the report)", unit="mm", low=0.0, low_open=True),
        _p("channel.a_p", "float", 1.0, "channel state coefficient a^p (eq. (2))", "paper, Sec. 2.2",
           low=-10.0, high=10.0),
        _p("channel.b_p", "float", 1.0, "control input coefficient b^p (eq. (2)), non-zero", "paper, Sec. 2.2",
           low=-10.0, high=10.0),
        _p("channel.c_p", "float", 1.0, "beam position output coefficient c^p (eq. (2)), non-zero", "paper, Sec. 2.2",
           low=-10.0, high=10.0),
        _p("channel.drift", "str", "paper", "channel drift: 'paper' as printed in eqs. (2)-(3), or 'lognormal' "
           "(stationary law exactly eq. (1))", "paper (eq. (2), eq. (3)); docs/model.md Sec. 1",
           choices=("paper", "lognormal")),
        _p("channel.scheme", "str", "implicit", "discretisation: 'explicit' Milstein (= Euler-Maruyama, additive "
           "noise) or drift-'implicit' Milstein (Halley solve per step)", "paper, Sec. 2.2 (implicit Milstein)",
           choices=("explicit", "implicit")),
        _p("aperture.a_l", "float", 0.995, "aperture coefficient a^l = 1 - k1 dT / gamma1 (eq. (6))",
           "assumption: normalised value, k1/gamma1 = 5 1/s at dT = 1 ms (the paper's SI constants give "
           "meaningless magnitudes)", low=-1.0, high=1.0, low_open=True, high_open=True),
        _p("aperture.r_l", "float", 0.01, "aperture noise gain r^l per step (eq. (6))",
           "assumption: normalised; gives a stationary aperture std of 0.1 mm", unit="mm", low=0.0, high=1e3),
        _p("aperture.c_l", "float", 1.0, "aperture output coefficient c^l (eq. (6)), non-zero",
           "paper, Sec. 2.3 (c^l = 1)", low=-10.0, high=10.0),
        _p("link.d", "float", 1.0, "transmitter-receiver distance factor d in y = d (theta - alpha)",
           "assumption: positions are expressed in the receiver plane, so d = 1", low=0.0, high=1e6,
           low_open=True),
        _p("sampling.dt", "float", 1e-3, "sampling time Delta t (also the node sample period)",
           "assumption: the paper gives none; 1 ms keeps the explicit scheme positive (docs/model.md Sec. 1) and "
           "matches the 1 kHz real-time target", unit="s", low=0.0, high=1.0, low_open=True),
        _p("detector.radius", "float", 0.25, "photodetector radius", "paper, Table 1 (diameter 0.5 mm)",
           unit="mm", low=0.0, low_open=True),
        _p("detector.waist", "float", 2.0, "Gaussian beam waist w_z (1/e^2 radius) at the receiver",
           "assumption: the paper says only that the beam is larger than the aperture (Sec. 3)",
           unit="mm", low=0.0, low_open=True),
        _p("synthesis.region_p", "float", 2.0, "half-width of the deviation region |x^p - x*| over which H "
           "bounds the nonlinearity", "assumption: half the operating point; covers the closed-loop excursions",
           unit="mm", low=0.0, low_open=True),
        _p("synthesis.region_l", "float", 1.0, "half-width of the aperture region |x^l| checked in simulation",
           "assumption: 10 stationary standard deviations of the aperture", unit="mm", low=0.0, low_open=True),
        _p("synthesis.solver", "str", "CLARABEL", "SDP solver for the LMI", "project choice: cvxpy with Clarabel (interior point, open source); SCS and CVXOPT as cross-checks",
           choices=("CLARABEL", "SCS", "CVXOPT")),
        _p("synthesis.delay_margin_target", "int", 1, "delay_aware gain: extra samples of latency, unknown to the "
           "controller, the loop must tolerate", "assumption: one sample, the slip a real-time loop makes when a "
           "control arrives after the channel's slot (docs/control.md)", low=1, high=5),
        _p("synthesis.extra_latency_variance_factor", "float", 4.0, "delay_aware gain: largest var(y) of the "
           "linear loop under that extra latency, as a multiple of the minimum-variance reference",
           "assumption: a damped loop when latency slips (without a bound the optimum sits on the stability "
           "boundary of the slower link); 4 costs 1-6 % of nominal variance here (docs/control.md)",
           low=1.0, high=1e6, low_open=True),
        _p("feedback.latency_steps", "int", 0, "feedback-link latency in samples (the controller designs for it; "
           "the largest supported is 20)", "assumption: ideal link", low=0, high=MAX_LATENCY_STEPS),
        _p("feedback.drop_probability", "float", 0.0, "probability that a feedback sample is lost",
           "assumption: ideal link", low=0.0, high=1.0, high_open=True),
        _p("control.open_loop", "bool", False, "publish u = 0 instead of the state feedback", "run option"),
        _p("control.gain_source", "str", "delay_aware", "which law runs: 'delay_aware' (predictor/LQ gain for the "
           "link latency with a Theorem 1 certificate), 'min_epsilon' (Theorem 1's minimum-epsilon gain on the "
           "delay-augmented plant; 'synthesize' is its former name), or 'fixed' (control.fixed_gain on the held "
           "measurement, no prediction)", "run option (docs/control.md)",
           choices=("delay_aware", "min_epsilon", "fixed", "synthesize")),
        _p("control.fixed_gain", "float_array", [0.275, -0.019], "the gain K used when gain_source is 'fixed'",
           "paper, Sec. 5.1 (K = [0.275, -0.019])", length=2),
        _p("run.seed", "int", 1, "seed of the noise streams", "run option", low=0, high=2**63 - 1),
        _p("run.steps", "int", 10000, "number of samples of a run", "assumption: 10 s at 1 kHz", low=1,
           high=10**9),
        _p("run.mode", "str", "lockstep", "node timing: 'lockstep' (deterministic) or 'realtime' (wall clock)",
           "run option", choices=("lockstep", "realtime")),
        _p("run.executor", "str", "events", "rclpy executor: 'events' (EventsExecutor) or 'single'",
           "measured (BENCHMARKS.md): EventsExecutor with spin_once timeouts is 3-4x the SingleThreadedExecutor here", choices=("events", "single")),
        _p("run.lockstep_inputs", "str", "executor", "lockstep only: how a node takes its inputs: 'yield' (direct "
           "takes, busy polling with sched_yield while none is waiting), 'wait' (direct takes, blocking in an rcl "
           "wait set) or 'executor' (a subscription callback per message)", "measured (BENCHMARKS.md): per hop the "
           "cost is the wake-up of a sleeping process, which busy polling avoids", choices=("yield", "wait", "executor")),
        _p("run.middleware_niceness", "int", 10, "real time only: niceness given to every thread of a node "
           "process except its periodic loop (DDS receive/event threads; 0 = leave them alone)",
           "measured (BENCHMARKS.md): more slots on time, slightly staler inputs; needs no privileges",
           low=0, high=19),
        _p("run.watchdog_s", "float", 1.0, "longest time a running node may go without serving its slots "
           "(its progress report stands still) before the launcher names it and ends the run with exit 6; "
           "armed after the node's first input of the run", "assumption: 1,000 samples at 1 kHz; a healthy node "
           "reports every 0.25 s", unit="s", low=0.5, high=3600.0),
        _p("run.realtime_priority", "int", 0, "real time only: SCHED_FIFO priority of each node's periodic "
           "loop thread (0 = normal scheduling; > 0 needs CAP_SYS_NICE or an RLIMIT_RTPRIO that allows it)",
           "run option: normal scheduling needs no privileges (BENCHMARKS.md measures both)", low=0, high=98),
    )
}


def nearest_parameter(name: str, candidates: Iterable[str] | None = None) -> str | None:
    """The valid name a misspelled ``name`` most likely meant (default candidates: the scenario's): one
    with the same last component (``mode`` -> ``run.mode``), else the closest by difflib (whole name, then
    last component)."""
    import difflib

    pool = sorted(set(PARAMETERS if candidates is None else candidates))
    tail = name.rsplit(".", 1)[-1]
    same_tail = [c for c in pool if c.rsplit(".", 1)[-1] == tail]
    if same_tail:
        return same_tail[0]
    close = difflib.get_close_matches(name, pool, n=1, cutoff=0.6)
    if close:
        return close[0]
    tails: dict[str, str] = {}
    for c in pool:
        tails.setdefault(c.rsplit(".", 1)[-1], c)
    close = difflib.get_close_matches(tail, list(tails), n=1, cutoff=0.6)
    return tails[close[0]] if close else None


def validate_value(name: str, value: Any) -> Any:
    """Validate one parameter value against its spec and return it normalised.

    Raises
    ------
    ParameterError
        If the name is unknown or the value has the wrong type or range.
    """
    spec = PARAMETERS.get(name)
    if spec is None:
        hint = nearest_parameter(name)
        raise ParameterError(f"unknown parameter {shown(name)}" + (f"; did you mean '{hint}'?" if hint else "")
                             + f" (known parameters: {', '.join(sorted(PARAMETERS))})")
    given, expected = value, spec.range_text

    def bad(hint: str = "") -> ParameterError:
        # built only on failure: loading a scenario validates about 130 values
        return ParameterError(f"parameter '{name}' = {shown(given)} is invalid: expected {expected()}{hint}")

    if spec.kind == "bool":
        if not isinstance(value, bool):
            raise bad()
        return value
    if spec.kind == "str":
        if not isinstance(value, str) or value not in spec.choices:
            raise bad()
        return value
    if spec.kind == "float_array":
        if not isinstance(value, (list, tuple)) or len(value) != spec.length:
            raise bad()
        out = []
        for item in value:
            if not isinstance(item, float) or not math.isfinite(item):
                raise bad()
            out.append(float(item))
        return out
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise bad()
    if spec.kind == "int":
        # A float, even 2.0, is refused: ROS 2 refuses a double for an integer parameter, so the nodes
        # would reject a file that the command-line tools accepted.
        if isinstance(value, float):
            raise bad()
    else:
        if isinstance(value, int):
            # ROS 2 refuses an integer for a double parameter: say so here rather than in a node.
            raise bad(f" (write {value}.0: ROS 2 parameters are typed)")
        value = float(value)
        if not math.isfinite(value):
            raise bad()
    if spec.low is not None and (value < spec.low or (spec.low_open and value == spec.low)):
        raise bad()
    if spec.high is not None and (value > spec.high or (spec.high_open and value == spec.high)):
        raise bad()
    return value


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Flatten nested mappings into dotted ROS parameter names."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def _section_name(key: str) -> str | None:
    """The section a top-level key addresses: ``/**``, or a node name written with or without one '/'."""
    if key == "/**":
        return key
    name = key[1:] if key.startswith("/") else key
    return name if name in NODE_NAMES else None


def read_parameter_file(path: str | Path, other_names: Callable[[str], bool] | None = None) -> dict[str, dict[str, Any]]:
    """Read a ROS 2 parameters file into ``{section: {dotted name: value}}``.

    Values are typed as rcl types them (:mod:`fso_ros.paramfile`), so a file means the
    same here as in the nodes. Every key of every section is validated; unknown sections
    or keys raise :class:`ParameterError`, and so does a node section that sets a scenario
    parameter to another value than the one every other node gets (from ``/**`` or the
    default): the graph would run two different scenarios.

    ``other_names`` accepts names that are not scenario parameters (a node's own parameters, which
    the node checks itself); they are left out of the result.

    Raises
    ------
    ParameterError
        Naming the file, the line, the parameter, the value and the allowed range.
    """
    origin = f"parameter file '{path}'"
    document = read_document(path)
    sections: dict[str, dict[str, Any]] = {}
    lines: dict[str, dict[str, int]] = {}
    section_lines: dict[str, tuple[str, int]] = {}
    for key, entry in document.items():
        name = _section_name(key)
        if name is None:
            raise ParameterError(f"{origin}, line {entry.line}: unknown section {shown(key)}; expected '/**' or one of "
                                 f"{', '.join(NODE_NAMES)}")
        if name in section_lines:
            # rcl merges the two silently (and a later section wins over an earlier one)
            first_key, first_line = section_lines[name]
            raise ParameterError(f"{origin}, line {entry.line}: section '{key}' appears twice (first as "
                                 f"'{first_key}' at line {first_line}); merge them into one")
        section_lines[name] = (key, entry.line)
        body = entry.value
        if not isinstance(body, dict) or set(body) != {"ros__parameters"}:
            raise ParameterError(f"{origin}, line {entry.line}: section '{key}' must contain exactly "
                                 "'ros__parameters'")
        params = body["ros__parameters"]
        if not isinstance(params.value, dict):
            raise ParameterError(f"{origin}, line {params.line}: '{key}.ros__parameters' must be a mapping")
        flat_entries = flatten_entries(params.value, origin)
        flat: dict[str, Any] = {}
        for dotted, leaf in sorted(flat_entries.items(), key=lambda item: item[1].line):
            if dotted not in PARAMETERS and other_names is not None and other_names(dotted):
                continue
            try:
                flat[dotted] = validate_value(dotted, leaf.value)
            except ParameterError as exc:
                raise ParameterError(f"{path}, line {leaf.line}: section '{key}': {exc}") from None
        sections[name] = flat
        lines[name] = {dotted: leaf.line for dotted, leaf in flat_entries.items() if dotted in flat}
    _check_sections_agree(origin, sections, lines, section_lines)
    return sections


def _check_sections_agree(origin: str, sections: Mapping[str, Mapping[str, Any]],
                          lines: Mapping[str, Mapping[str, int]],
                          section_lines: Mapping[str, tuple[str, int]]) -> None:
    """Every node must see one scenario: a node section may only repeat what ``/**`` (or the default) gives.

    rcl applies the sections in file order (a later one wins), the command-line tools apply the node
    section last; with this rule the order cannot matter and no node runs another scenario.
    """
    shared = sections.get("/**", {})
    for name, values in sections.items():
        if name == "/**":
            continue
        for dotted, value in values.items():
            spec = PARAMETERS[dotted]
            where = f"section '{section_lines[name][0]}' (line {lines[name][dotted]})"
            if dotted in shared:
                if shared[dotted] != value:
                    raise ParameterError(
                        f"{origin}: parameter '{dotted}' = {value!r} in {where} differs from {shared[dotted]!r} in "
                        f"section '/**' (line {lines['/**'][dotted]}): every node must see the same scenario; set "
                        "it in '/**' only")
            elif value != spec.default:
                raise ParameterError(
                    f"{origin}: parameter '{dotted}' = {value!r} in {where} would be seen by that node only (section "
                    f"'/**' leaves the default {spec.default!r}): every node must see the same scenario; set it in "
                    "'/**'")


def load_parameters(path: str | Path | None = None, node_name: str | None = None,
                    overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Defaults, then the file's ``/**`` section, then ``node_name``'s section, then overrides."""
    values = {name: spec.default for name, spec in PARAMETERS.items()}
    if path is not None:
        sections = read_parameter_file(path)
        values.update(sections.get("/**", {}))
        if node_name is not None:
            values.update(sections.get(node_name, {}))
    for key, value in (overrides or {}).items():
        values[key] = validate_value(key, value)
    return values


@dataclass(frozen=True)
class ChannelParams:
    """Lognormal channel of eq. (2) with the autocorrelation constants of eqs. (3)-(4)."""

    sigma2: float
    tau_c: float
    I0: float
    a_p: float
    b_p: float
    c_p: float
    drift: str
    scheme: str
    dt: float

    @property
    def K(self) -> float:
        r"""Diffusion constant, eq. (4).

        .. math:: K = \frac{2 I_0^2 e^{\sigma^2}(e^{\sigma^2}-1)}{\tau_c}
        """
        return 2.0 * self.I0**2 * math.exp(self.sigma2) * math.expm1(self.sigma2) / self.tau_c

    @property
    def r_p(self) -> float:
        r"""Noise gain :math:`r^p = \sqrt{K \Delta t}` (eq. (3))."""
        return math.sqrt(self.K * self.dt)

    @property
    def log_center(self) -> float:
        r"""The :math:`m` of the drift :math:`-\frac{K}{2\sigma^2 x}(\ln x - m)`.

        ``paper``: :math:`m = \ln I_0` (eq. (3) as printed); ``lognormal``:
        :math:`m = \ln I_0 - 3\sigma^2/2`, whose stationary law is eq. (1).
        """
        shift = 0.0 if self.drift == "paper" else 1.5 * self.sigma2
        return math.log(self.I0) - shift

    @property
    def operating_point(self) -> float:
        """The zero of the drift, :math:`x^* = e^m`; ``phi(x*) = 0`` holds there."""
        return math.exp(self.log_center)

    @property
    def drift_gain(self) -> float:
        r""":math:`c = \Delta t\,K / (2\sigma^2)`, the drift increment is :math:`-c(\ln x - m)/x`."""
        return self.dt * self.K / (2.0 * self.sigma2)


@dataclass(frozen=True)
class ApertureParams:
    """Receiving-aperture motion of eq. (6)."""

    a_l: float
    r_l: float
    c_l: float


@dataclass(frozen=True)
class FeedbackParams:
    """Emulated low-bandwidth feedback link."""

    latency_steps: int = 0
    drop_probability: float = 0.0

    @property
    def ideal(self) -> bool:
        return self.latency_steps == 0 and self.drop_probability == 0.0


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: everything the models, synthesis and nodes need."""

    channel: ChannelParams
    aperture: ApertureParams
    d: float
    dt: float
    detector_radius: float
    detector_waist: float
    region_p: float
    region_l: float
    solver: str
    feedback: FeedbackParams
    open_loop: bool
    gain_source: str
    fixed_gain: tuple[float, float]
    seed: int
    steps: int
    mode: str
    executor: str
    realtime_priority: int = 0
    middleware_niceness: int = 10
    watchdog_s: float = 1.0
    lockstep_inputs: str = "executor"
    delay_margin_target: int = 1
    extra_latency_variance_factor: float = 4.0
    values: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def with_values(self, **overrides: Any) -> Scenario:
        """A new scenario with dotted-name overrides (``with_values(**{'run.seed': 3})``)."""
        merged = dict(self.values)
        for key, value in overrides.items():
            merged[key] = validate_value(key, value)
        return scenario_from_values(merged)


def _check_channel_scales(channel: ChannelParams) -> None:
    """The channel's derived constants must be positive normal doubles, or the model silently stops moving.

    ``K = 2 I0^2 e^sigma2 (e^sigma2 - 1) / tau_c`` and ``r_p = sqrt(K dt)``: with ``I0 = 1e-300`` the
    square underflows to 0, the noise and the drift vanish and every run is a constant. Each check
    names the parameter that takes the constant out of range, in the order the formula uses them.
    """
    tiny, huge = sys.float_info.min, sys.float_info.max
    square = channel.I0 * channel.I0
    formula = "K = 2 I0^2 e^sigma2 (e^sigma2 - 1) / tau_c"
    if not tiny <= square <= huge:
        raise ParameterError(f"parameter 'channel.I0' = {channel.I0:g} mm is invalid: I0^2 = {square:g} is outside the "
                             f"normal doubles [{tiny:.3g}, {huge:.3g}], so {formula} is meaningless")
    K = channel.K
    if not tiny <= K <= huge:
        raise ParameterError(f"parameter 'channel.tau_c' = {channel.tau_c:g} s is invalid with channel.I0 = "
                             f"{channel.I0:g} mm and channel.sigma2 = {channel.sigma2:g}: {formula} = {K:g} is outside "
                             f"the normal doubles [{tiny:.3g}, {huge:.3g}]")
    if not tiny <= K * channel.dt:
        raise ParameterError(f"parameter 'sampling.dt' = {channel.dt:g} s is invalid for this channel: the noise "
                             f"gain r_p = sqrt(K dt) underflows (K = {K:g})")


def scenario_from_values(values: Mapping[str, Any]) -> Scenario:
    """Build a :class:`Scenario` from dotted parameter values, checking cross-parameter rules."""
    full = {name: spec.default for name, spec in PARAMETERS.items()}
    for key, value in values.items():
        full[key] = validate_value(key, value)
    for name in ("channel.b_p", "channel.c_p", "aperture.c_l"):
        if full[name] == 0.0:
            raise ParameterError(f"parameter '{name}' = 0.0 is invalid: expected a non-zero number")
    channel = ChannelParams(
        sigma2=full["channel.sigma2"], tau_c=full["channel.tau_c"], I0=full["channel.I0"],
        a_p=full["channel.a_p"], b_p=full["channel.b_p"], c_p=full["channel.c_p"],
        drift=full["channel.drift"], scheme=full["channel.scheme"], dt=full["sampling.dt"],
    )
    _check_channel_scales(channel)
    # The drift-implicit equation z + c (ln z - m)/z = rhs has a unique root for every rhs
    # exactly when c < 2 x*^2 e^3 (then its left side is increasing in ln z). Both sides scale
    # with I0^2, so the test is made on the I0-free ratio: an extreme I0 (whose own range is
    # checked above) can then never be blamed on dt.
    shift = math.log(channel.I0) - channel.log_center  # x* = I0 e^-shift
    ratio = channel.dt * math.exp(channel.sigma2) * math.expm1(channel.sigma2) / (channel.tau_c * channel.sigma2)
    if not ratio < 2.0 * math.exp(3.0 - 2.0 * shift):
        limit = 2.0 * channel.operating_point**2 * math.e**3
        raise ParameterError(
            f"parameter 'sampling.dt' = {channel.dt:g} is too large for this channel: dt*K/(2 sigma^2) = "
            f"{channel.drift_gain:.4g} must stay below 2 x*^2 e^3 = {limit:.4g}")
    if full["synthesis.region_p"] >= channel.operating_point:
        raise ParameterError(
            f"parameter 'synthesis.region_p' = {full['synthesis.region_p']:g} mm is invalid: the region must stay "
            f"inside x^p > 0, i.e. below the operating point x* = {channel.operating_point:.6g} mm")
    return Scenario(
        channel=channel,
        aperture=ApertureParams(a_l=full["aperture.a_l"], r_l=full["aperture.r_l"], c_l=full["aperture.c_l"]),
        d=full["link.d"], dt=full["sampling.dt"],
        detector_radius=full["detector.radius"], detector_waist=full["detector.waist"],
        region_p=full["synthesis.region_p"], region_l=full["synthesis.region_l"],
        solver=full["synthesis.solver"],
        feedback=FeedbackParams(latency_steps=full["feedback.latency_steps"],
                                drop_probability=full["feedback.drop_probability"]),
        open_loop=full["control.open_loop"],
        gain_source="min_epsilon" if full["control.gain_source"] == "synthesize" else full["control.gain_source"],
        fixed_gain=(full["control.fixed_gain"][0], full["control.fixed_gain"][1]),
        seed=full["run.seed"], steps=full["run.steps"], mode=full["run.mode"], executor=full["run.executor"],
        realtime_priority=full["run.realtime_priority"], middleware_niceness=full["run.middleware_niceness"],
        watchdog_s=full["run.watchdog_s"], lockstep_inputs=full["run.lockstep_inputs"],
        delay_margin_target=full["synthesis.delay_margin_target"],
        extra_latency_variance_factor=full["synthesis.extra_latency_variance_factor"],
        values=full,
    )


def load_scenario(path: str | Path | None = None, node_name: str | None = None,
                  overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Load, validate and build the scenario of a parameter file (defaults if ``path`` is None)."""
    return scenario_from_values(load_parameters(path, node_name, overrides))


def default_params_file() -> Path:
    """``config/paper.yaml``: next to the package in a checkout, or under the ament share dir."""
    here = Path(__file__).resolve().parent
    candidates = [here.parent / "config" / "paper.yaml"]
    try:
        from ament_index_python.packages import get_package_share_directory  # type: ignore[import-not-found]

        candidates.append(Path(get_package_share_directory("fso_ros")) / "config" / "paper.yaml")
    except Exception:  # noqa: BLE001 - ament index is optional outside a ROS install
        pass
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise ParameterError("cannot find config/paper.yaml; pass --params FILE")


def parameter_table_markdown() -> str:
    """The documentation table of every parameter: name, type, range, default, unit, source."""
    rows = ["| parameter | type | allowed | default | unit | source |", "|---|---|---|---|---|---|"]
    for spec in PARAMETERS.values():
        rows.append(f"| `{spec.name}` | {spec.kind} | {spec.range_text()} | `{spec.default}` | {spec.unit} | "
                    f"{spec.source} |")
    return "\n".join(rows)

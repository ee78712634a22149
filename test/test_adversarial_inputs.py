"""Adversarial inputs to the command-line tools and the nodes: never a traceback, a hang or a silent wrong result.

Every bad input gives exit 2 and one line on stderr naming the argument or parameter (exit 5 for
a bag), in bounded time. References: the rcl parser itself (``rclpy.init`` with ``--params-file``
or ``-p``, then a node), which the command-line tools must agree with on every file; the README's
exit codes; the limits stated in fso_ros.paramfile, fso_ros.simulation and fso_ros.launch.

Most cases run ``fso_ros.cli.main`` in this process (a subprocess costs ~1 s of imports); a few run
the real entry points (``python -m fso_ros.cli``, a node executable).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fso_ros.cli import main
from fso_ros.config import PARAMETERS, load_scenario, read_parameter_file
from fso_ros.errors import ParameterError
from fso_ros.paramfile import MAX_DEPTH, MAX_FILE_BYTES, parse_value_text, scalar_value
from fso_ros.simulation import MAX_RECORDED_STEPS, MAX_RUNS, MAX_SAMPLE_STEPS

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "config" / "paper.yaml"
BAG = REPO / "bags" / "paper_open"


def run_cli(*argv: str, limit_s: float = 5.0) -> tuple[int, str, str]:
    """``fso ARGV`` in this process: (exit code, stdout, stderr); fails if it takes longer than ``limit_s``."""
    out, err = io.StringIO(), io.StringIO()
    start = time.monotonic()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(argv))
        except SystemExit as exc:  # argparse
            code = int(exc.code or 0)
    elapsed = time.monotonic() - start
    assert elapsed < limit_s, f"fso {' '.join(argv)} took {elapsed:.1f} s"
    return code, out.getvalue(), err.getvalue()


def assert_one_line_error(code: int, stderr: str, *fragments: str, exit_code: int = 2) -> str:
    assert code == exit_code, stderr
    assert "Traceback" not in stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert " error: " in lines[0]
    for fragment in fragments:
        assert fragment in lines[0], f"{fragment!r} not in {lines[0]!r}"
    return lines[0]


def params_text(body: str) -> str:
    """A parameter file whose ``/**`` section holds ``body`` (indented YAML lines)."""
    return "/**:\n  ros__parameters:\n" + body


def one(section: str, key: str, value: str) -> str:
    return params_text(f"    {section}:\n      {key}: {value}\n")


# ------------------------------------------------------------------------------------------------
# rcl's value rules (measured with rclpy 7.1.6 / rcl_yaml_param_parser on this machine)
# ------------------------------------------------------------------------------------------------
#: value text -> (rcl's type, value) as rcl parsed it in a --params-file (measured, see the module docstring
#: of fso_ros.paramfile); PyYAML's safe_load disagrees on the rows marked '# PyYAML: ...'.
RCL_TABLE: list[tuple[str, Any]] = [
    ("1.0e300", 1e300),            # PyYAML: str
    ("1e3", 1000.0),               # PyYAML: str
    ("1E3", 1000.0),               # PyYAML: str
    (".inf", math.inf),
    ("-.inf", -math.inf),
    ("inf", math.inf),             # PyYAML: str
    ("Infinity", math.inf),        # PyYAML: str
    ("0x10", 16),
    ("-0x10", -16),                # PyYAML: -16
    ("010", 8),                    # PyYAML: 8
    ("08", 8.0),                   # PyYAML: str
    ("0o10", "0o10"),              # PyYAML: str
    ("0b10", "0b10"),              # PyYAML: 2
    ("1_000", "1_000"),            # PyYAML: 1000
    ("1:30", "1:30"),              # PyYAML: 90
    ("yes", True), ("no", False), ("Yes", True), ("y", True), ("n", False), ("on", True), ("off", False),
    ("True", True), ("TRUE", True),
    ("tRue", "tRue"),              # PyYAML: str
    ("~", "~"),                    # PyYAML: None
    ("null", "null"),              # PyYAML: None
    ("2001-12-14", "2001-12-14"),  # PyYAML: datetime.date
    ("+1", 1), ("-0", 0), ("1.", 1.0), (".5", 0.5),
    ("0x1p3", 8.0),                # PyYAML: str
    ("1e999", "1e999"),            # PyYAML: str; strtod: ERANGE
    ("1e-310", "1e-310"),          # below the smallest normal double: ERANGE
    ("2.2250738585072014e-308", 2.2250738585072014e-308),
    ("9223372036854775807", 9223372036854775807),
    ("9223372036854775808", 9.223372036854776e18),  # beyond int64: a double
    ("'1.0'", "1.0"), ('"1.0"', "1.0"), ("!!str 1.0", "1.0"), ("'yes'", "yes"),
    ("[1, 2]", [1, 2]), ("[1.0, 2.0]", [1.0, 2.0]), ("[yes, no]", [True, False]), ("[1.0, 1e3, inf]", [1.0, 1000.0, math.inf]),
]


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("text, expected", RCL_TABLE, ids=[t for t, _ in RCL_TABLE])
def test_values_are_typed_as_rcl_types_them(text: str, expected: Any) -> None:
    value = parse_value_text(text, "probe")
    assert _same(value, expected), f"{text!r}: {value!r} != rcl's {expected!r}"


def test_nan_is_a_double() -> None:
    for text in (".nan", "nan", "NaN", ".NaN"):
        value = scalar_value(text)
        assert isinstance(value, float) and math.isnan(value), text


@pytest.fixture(scope="module")
def ros_domain() -> Iterator[int]:
    """A leased domain for the in-process rclpy contexts of this module (no other graph sees them)."""
    from fso_ros.ros.domain import choose_free_domain_id

    lease = choose_free_domain_id()
    try:
        yield lease.domain_id
    finally:
        lease.release()


def _rcl_parameters(path: Path, domain_id: int) -> Any:
    """What rcl makes of a parameter file: {name: value} of the node 'probe', or ('refused', message)."""
    import rclpy

    context = rclpy.Context()
    try:
        rclpy.init(args=["--ros-args", "--params-file", str(path)], context=context, domain_id=domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    except RuntimeError as exc:
        return ("refused", str(exc))
    try:
        node = rclpy.create_node("probe", context=context, automatically_declare_parameters_from_overrides=True)
        try:
            return {name: p.value for name, p in node._parameters.items()
                    if name not in ("use_sim_time", "start_type_description_service")}
        finally:
            node.destroy_node()
    except Exception as exc:  # noqa: BLE001 - e.g. an empty list cannot be declared
        return ("refused", str(exc))
    finally:
        rclpy.try_shutdown(context=context)


def test_rcl_itself_agrees_with_the_table(tmp_path: Path, ros_domain: int) -> None:
    """The table above is what rcl does today: each value through rcl's own parser (~20 ms each)."""
    for index, (text, expected) in enumerate(RCL_TABLE):
        path = tmp_path / f"v{index}.yaml"
        path.write_text(params_text(f"    probe: {text}\n"), encoding="utf-8")
        got = _rcl_parameters(path, ros_domain)
        assert isinstance(got, dict), (text, got)
        assert _same(got["probe"], expected), f"rcl reads {text!r} as {got['probe']!r}, the table says {expected!r}"


def test_rcl_types_p_values_as_set_values_are_typed(ros_domain: int) -> None:
    """``-p probe:=TEXT`` (how the launcher passes --set values to the nodes) is typed like the table too."""
    import rclpy

    for text, expected in RCL_TABLE:
        context = rclpy.Context()
        rclpy.init(args=["--ros-args", "-p", f"probe:={text}"], context=context, domain_id=ros_domain,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        try:
            node = rclpy.create_node("probe", context=context, automatically_declare_parameters_from_overrides=True)
            got = node.get_parameter("probe").value
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=context)
        assert _same(got, expected), f"rcl reads -p probe:={text} as {got!r}, the table says {expected!r}"


def test_quoted_strings_reach_a_node_unchanged(ros_domain: int) -> None:
    """The launcher passes paths as ``-p name:='...'``: rcl must hand the node exactly the string."""
    import rclpy

    from fso_ros.paramfile import ros_string

    for value in ("runs/a'b #c/x.json", "runs/1e3", "true", "[x", "{a}", "~", "a: b", "-", "  lead", "ü/ö"):
        context = rclpy.Context()
        rclpy.init(args=["--ros-args", "-p", f"probe:={ros_string(value)}"], context=context, domain_id=ros_domain,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        try:
            node = rclpy.create_node("probe", context=context, automatically_declare_parameters_from_overrides=True)
            got = node.get_parameter("probe").value
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=context)
        assert got == value
    with pytest.raises(ParameterError, match="control character"):
        ros_string("a\nb")


# ------------------------------------------------------------------------------------------------
# The same files to the command-line tools and to a node
# ------------------------------------------------------------------------------------------------
#: Files whose typing matters: the CLI and a node built by rclpy from the same file must both accept
#: (with the same values) or both refuse.
TYPED_FILES: dict[str, str] = {
    "paper": PAPER.read_text(encoding="utf-8"),
    "tau_c-1.0e300": one("channel", "tau_c", "1.0e300"),
    "sigma2-1.0e300": one("channel", "sigma2", "1.0e300"),
    "tau_c-1e-1": one("channel", "tau_c", "1e-1"),
    "tau_c-int": one("channel", "tau_c", "1"),
    "tau_c-inf": one("channel", "tau_c", ".inf"),
    "tau_c-inf-word": one("channel", "tau_c", "inf"),
    "tau_c-nan": one("channel", "tau_c", "nan"),
    "tau_c-08": one("channel", "tau_c", "08"),
    "tau_c-hexfloat": one("channel", "tau_c", "0x1p-3"),
    "tau_c-quoted": one("channel", "tau_c", "'0.1'"),
    "tau_c-str-tag": one("channel", "tau_c", "!!str 0.1"),
    "tau_c-tilde": one("channel", "tau_c", "~"),
    "tau_c-underflow": one("channel", "tau_c", "1e-310"),
    "steps-1e3": one("run", "steps", "1e3"),
    "steps-hex": one("run", "steps", "0x10"),
    "steps-octal": one("run", "steps", "010"),
    "steps-underscore": one("run", "steps", "1_000"),
    "steps-sexagesimal": one("run", "steps", "1:30"),
    "seed-int64-overflow": one("run", "seed", "9223372036854775808"),
    "open_loop-yes": one("control", "open_loop", "yes"),
    "open_loop-On": one("control", "open_loop", "On"),
    "open_loop-tRue": one("control", "open_loop", "tRue"),
    "drift-quoted": one("channel", "drift", "'lognormal'"),
    "drift-null": one("channel", "drift", "null"),
    "gain-ints": one("control", "fixed_gain", "[1, 0]"),
    "gain-doubles": one("control", "fixed_gain", "[0.5, -0.1]"),
    "gain-1e0": one("control", "fixed_gain", "[1e0, -1e-1]"),
    "I0-tiny": one("channel", "I0", "1e-300"),
    "node-section-same": params_text("    sampling:\n      dt: 0.001\n")
    + "transmitter_channel:\n  ros__parameters:\n    sampling:\n      dt: 0.001\n",
    "node-section-slash": "/receiving_aperture:\n  ros__parameters:\n    run:\n      seed: 7\n"
    "/**:\n  ros__parameters:\n    run:\n      seed: 7\n",
}

#: Files rcl accepts but the command-line tools refuse on purpose (see fso_ros.paramfile): the node
#: executables refuse them too, because run_node checks its arguments with the same reader first.
STRICTER_FILES: dict[str, tuple[str, str]] = {
    "node-section-other-dt": (params_text("    sampling:\n      dt: 0.001\n")
                              + "transmitter_channel:\n  ros__parameters:\n    sampling:\n      dt: 0.002\n",
                              "'sampling.dt' = 0.002 in section 'transmitter_channel' (line 8) differs from 0.001 "
                              "in section '/**' (line 4)"),
    "node-section-only": ("receiving_aperture:\n  ros__parameters:\n    sampling:\n      dt: 0.002\n",
                          "'sampling.dt' = 0.002 in section 'receiving_aperture' (line 4) would be seen by that "
                          "node only"),
    "duplicate-wildcard": (params_text("    sampling:\n      dt: 0.001\n") + params_text("    run:\n      seed: 3\n"),
                           "line 5: section '/**' appears twice (first at line 1)"),
    "same-node-twice": ("receiving_aperture:\n  ros__parameters:\n    run: {seed: 1}\n"
                        "/receiving_aperture:\n  ros__parameters:\n    run: {seed: 1}\n",
                        "section '/receiving_aperture' appears twice (first as 'receiving_aperture' at line 1)"),
    "duplicate-key": (params_text("    run:\n      seed: 1\n      seed: 2\n"),
                      "line 5: duplicate key 'seed' (first at line 4)"),
    "dotted-repeat": (params_text("    run:\n      seed: 1\n    run.seed: 2\n"),
                      "parameter 'run.seed' is set twice (also at line 4)"),
    "two-documents": (params_text("    run:\n      seed: 1\n") + "---\n" + params_text("    run:\n      seed: 2\n"),
                      "a second YAML document"),
    "anchor": (params_text("    run: &r\n      seed: 1\n"), "anchor '&r'"),
    "float-tag": (one("channel", "tau_c", "!!float 1"), "tag 'tag:yaml.org,2002:float' is not supported"),
    "empty-file": ("", "is empty"),
}

#: Files rcl refuses outright: both refuse (the node's message is the CLI's, one line).
RCL_REFUSED_FILES: dict[str, tuple[str, str]] = {
    "alias": (params_text("    run:\n      seed: &s 1\n    other: *s\n"), "anchor '&s'"),
    "empty-value": (params_text("    run:\n      seed:\n"), "line 4: no value"),
    "null-parameters": ("/**:\n  ros__parameters:\n", "line 2: no value"),
    "mixed-list": (one("control", "fixed_gain", "[1, 0.5]"), "a list mixes double and integer items"),
    "latin1": (one("channel", "drift", "caf\xe9"), "is not UTF-8 text: byte 0xe9 at line 4"),
    "tab-indent": ("/**:\n\tros__parameters:\n", "is not valid YAML"),
}


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_bytes(text.encode("latin-1") if name == "latin1" else text.encode("utf-8"))
    return path


def _node_result(path: Path, domain_id: int) -> Any:
    """Build the receiving_aperture node class from the file, through rcl only: its scenario values or 'refused'."""
    import rclpy

    from fso_ros.nodes.receiving_aperture import ReceivingAperture

    # the node class uses the default context: a context left initialised would make init fail, not the file
    assert not rclpy.ok(), "the default rclpy context is still initialised"
    try:
        rclpy.init(args=["--ros-args", "--params-file", str(path)], domain_id=domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    except RuntimeError as exc:
        return ("refused", str(exc))
    try:
        node = ReceivingAperture()
    except ParameterError as exc:
        return ("refused", str(exc))
    else:
        values = dict(node.scenario.values)
        node.destroy_node()
        return values
    finally:
        rclpy.try_shutdown()


def _cli_result(path: Path) -> Any:
    try:
        return dict(load_scenario(path, node_name="receiving_aperture").values)
    except ParameterError as exc:
        return ("refused", str(exc))


def test_cli_and_node_agree_on_typed_files(tmp_path: Path, ros_domain: int) -> None:
    """Same file, same verdict, same values: the CLI's reader against rcl + the node's declarations."""
    disagreements = []
    accepted = 0
    for name, text in TYPED_FILES.items():
        path = _write(tmp_path, name, text)
        cli, node = _cli_result(path), _node_result(path, ros_domain)
        cli_ok, node_ok = isinstance(cli, dict), isinstance(node, dict)
        if cli_ok != node_ok or (cli_ok and not all(_same(cli[k], node[k]) for k in PARAMETERS)):
            disagreements.append((name, cli, node))
        accepted += cli_ok
    assert not disagreements, disagreements
    # the corpus exercises both verdicts
    assert 8 <= accepted <= len(TYPED_FILES) - 8


def test_stricter_files_are_refused_by_cli_and_node_start(tmp_path: Path, ros_domain: int) -> None:
    """rcl alone accepts these; the CLI refuses them naming the line, and so does a node's start-up check."""
    from fso_ros.ros.args import check_ros_arguments

    for name, (text, fragment) in STRICTER_FILES.items():
        path = _write(tmp_path, name, text)
        assert isinstance(_rcl_parameters(path, ros_domain), dict), f"{name}: rcl refuses it now: move the case"
        with pytest.raises(ParameterError) as cli:
            read_parameter_file(path)
        assert fragment in str(cli.value) and "\n" not in str(cli.value), (name, str(cli.value))
        with pytest.raises(ParameterError) as node:
            check_ros_arguments(["prog", "--ros-args", "--params-file", str(path)])
        assert str(node.value) == str(cli.value)


def test_rcl_refused_files_are_refused_by_both(tmp_path: Path, ros_domain: int) -> None:
    for name, (text, fragment) in RCL_REFUSED_FILES.items():
        path = _write(tmp_path, name, text)
        assert _rcl_parameters(path, ros_domain)[0] == "refused", name
        with pytest.raises(ParameterError) as cli:
            read_parameter_file(path)
        assert fragment in str(cli.value) and "\n" not in str(cli.value), (name, str(cli.value))


def _node_executable(path: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fso_ros.nodes.receiving_aperture", "--ros-args", "--params-file",
                           str(path), *extra], capture_output=True, text=True, timeout=60, cwd=REPO)


@pytest.mark.parametrize("name", ["node-section-other-dt", "sigma2-1.0e300", "alias", "bad-p"])
def test_node_executable_refuses_in_one_line(tmp_path: Path, name: str) -> None:
    """The real node process: exit 2 and one line naming the problem, no traceback, no rcl log line."""
    extra: tuple[str, ...] = ()
    if name == "bad-p":
        text, fragment = PAPER.read_text(encoding="utf-8"), "-p 'run.seed:=[' is not valid YAML"
        extra = ("-p", "run.seed:=[")
    elif name in STRICTER_FILES:
        text, fragment = STRICTER_FILES[name]
    elif name in RCL_REFUSED_FILES:
        text, fragment = RCL_REFUSED_FILES[name]
    else:
        text, fragment = TYPED_FILES[name], "parameter 'channel.sigma2' = 1e+300 is invalid: expected a finite number in (0, 1]"
    proc = _node_executable(_write(tmp_path, name, text), *extra)
    line = assert_one_line_error(proc.returncode, proc.stderr, fragment)
    assert line.startswith("receiving_aperture.py: error: ") or line.startswith("__main__.py: error: "), line


# ------------------------------------------------------------------------------------------------
# Hostile parameter files through the command line (design, simulate, launch)
# ------------------------------------------------------------------------------------------------
BILLION_LAUGHS = ("a: &a [\"lol\",\"lol\",\"lol\",\"lol\",\"lol\",\"lol\",\"lol\",\"lol\",\"lol\"]\n"
                  + "".join(f"{chr(98 + i)}: &{chr(98 + i)} [" + ",".join([f"*{chr(97 + i)}"] * 9) + "]\n"
                            for i in range(8)))

HOSTILE_FILES: dict[str, tuple[bytes, str]] = {
    "binary": (bytes(range(256)) * 4, "parameter file"),
    "non-utf8": (b"/**:\n  ros__parameters:\n    channel:\n      drift: \xff\xfe\n", "is not UTF-8 text: byte 0xff at line 4"),
    "utf16": ("/**:\n  ros__parameters: {}\n".encode("utf-16"), "is not UTF-8 text"),
    "nul": (b"/**:\n  ros__parameters:\n    run: {seed: 1\x00}\n", "is not valid YAML"),
    "billion-laughs": (BILLION_LAUGHS.encode(), "anchor '&a'"),
    # libyaml stops at 1000 flow levels itself, long before the event builder sees them
    "deep-flow": (b"/**:\n  ros__parameters:\n    x: " + b"[" * 100_000 + b"\n", "maximum nesting depth"),
    "deep-map": (b"/**:\n  ros__parameters:\n    x: " + b"{a: " * 5_000 + b"\n", f"nested deeper than {MAX_DEPTH}"),
    "too-large": (b"#" * (MAX_FILE_BYTES + 1), f"at most {MAX_FILE_BYTES} are allowed"),
    "list-root": (b"- 1\n- 2\n", "not a list"),
    "scalar-root": (b"hello\n", "must map section names"),
    "python-tag": (one("channel", "drift", "!!python/object/apply:os.system ['true']").encode(), "is not supported"),
    "sigma2-1.0e300": (one("channel", "sigma2", "1.0e300").encode(), "'channel.sigma2' = 1e+300 is invalid"),
    "I0-tiny": (one("channel", "I0", "1e-300").encode(), "parameter 'channel.I0' = 1e-300 mm is invalid"),
    "node-section-dt": (STRICTER_FILES["node-section-other-dt"][0].encode(), "section 'transmitter_channel'"),
    "duplicate-wildcard": (STRICTER_FILES["duplicate-wildcard"][0].encode(), "line 5: section '/**' appears twice"),
}


@pytest.mark.parametrize("name", sorted(HOSTILE_FILES))
@pytest.mark.exclusive  # timing assertions: nothing else of the session runs beside it
def test_hostile_parameter_files(tmp_path: Path, name: str) -> None:
    """design, simulate and launch: exit 2, one line naming the file and the problem, within a second."""
    data, fragment = HOSTILE_FILES[name]
    path = tmp_path / f"{name}.yaml"
    path.write_bytes(data)
    for command in (["design"], ["simulate", "--steps", "10"], ["launch", "--run-dir", str(tmp_path / "run")]):
        code, stdout, stderr = run_cli(*command, "--params", str(path), limit_s=2.0)
        assert_one_line_error(code, stderr, fragment)
        assert stdout == ""
    assert not (tmp_path / "run").exists(), "launch created its run directory for a refused file"


def test_a_huge_value_is_quoted_short(tmp_path: Path) -> None:
    """The error line quotes the start of a 200 kB value and its length, not the value."""
    path = tmp_path / "huge.yaml"
    path.write_text(one("channel", "drift", "x" * 200_000), encoding="utf-8")
    code, _, stderr = run_cli("design", "--params", str(path))
    line = assert_one_line_error(code, stderr, "parameter 'channel.drift' = 'xxxx", "(200002 characters)",
                                 "expected one of 'paper', 'lognormal'")
    assert len(line) < 400


def test_fifo_and_devices_are_not_opened(tmp_path: Path) -> None:
    """A FIFO would block the reader forever, /dev/zero never ends."""
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    for path, fragment in ((fifo, "not a regular file"), (Path("/dev/zero"), "not a regular file"),
                           (tmp_path, "it is a directory"), (tmp_path / "missing.yaml", "No such file")):
        code, _, stderr = run_cli("design", "--params", str(path), limit_s=2.0)
        assert_one_line_error(code, stderr, f"'{path}'", fragment)


#: YAML-ish text: the characters that mean something to YAML, digits, and the words of a parameter file.
TEXTISH = st.lists(st.sampled_from(list("/*:{}[]&!'\"#-?|>%@`~., \n\t0123456789aeEnxr_") +
                                   ["ros__parameters", "channel", "sigma2", "run", "seed", "  ", "\n    ", "1e3",
                                    ".inf", "0x1p3", "&a ", "*a", "!!str "]),
                   max_size=60).map("".join)


@settings(max_examples=150, deadline=1000, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.one_of(st.binary(max_size=300), TEXTISH.map(lambda t: t.encode("utf-8")),
                      TEXTISH.map(lambda t: ("/**:\n  ros__parameters:\n    " + t).encode("utf-8"))))
def test_arbitrary_bytes_give_a_scenario_or_one_line(tmp_path: Path, data: bytes) -> None:
    """Arbitrary bytes or YAML-ish text as a parameter file: a scenario or a one-line ParameterError."""
    path = tmp_path / "fuzz.yaml"
    path.write_bytes(data)
    try:
        load_scenario(path)
    except ParameterError as exc:
        assert "\n" not in str(exc) and str(exc)


@settings(max_examples=150, deadline=1000)
@given(text=TEXTISH)
def test_arbitrary_set_values_give_a_value_or_one_line(text: str) -> None:
    from fso_ros.cliutil import parse_set

    try:
        parse_set([f"feedback.drop_probability={text}"])
    except ParameterError as exc:
        assert "\n" not in str(exc) and "feedback.drop_probability" in str(exc)


# ------------------------------------------------------------------------------------------------
# Arguments
# ------------------------------------------------------------------------------------------------
SET_VALUES = ["[", "{", "*a", "%", "@x", "`x`", "!!python/object/apply:os.system ['true']", "", "&a 0.5", "[1, 0.5]",
              "{a: 1}", "'0.5'", "1e999", "nan", "[0.5, [0.1]]", "1.0 2.0"]


@pytest.mark.parametrize("value", SET_VALUES)
def test_set_values(tmp_path: Path, value: str) -> None:
    code, _, stderr = run_cli("launch", "--params", str(PAPER), "--run-dir", str(tmp_path / "run"),
                              "--set", f"feedback.drop_probability={value}")
    assert_one_line_error(code, stderr, "feedback.drop_probability")
    assert not (tmp_path / "run").exists()


def test_set_value_types_follow_rcl() -> None:
    from fso_ros.cliutil import parse_set

    assert parse_set(["channel.tau_c=1e-1", "run.seed=0x10", "control.open_loop=yes",
                      "control.fixed_gain=[0.5, -1e-1]", "channel.drift='lognormal'"]) == {
        "channel.tau_c": 0.1, "run.seed": 16, "control.open_loop": True, "control.fixed_gain": [0.5, -0.1],
        "channel.drift": "lognormal"}
    assert parse_value_text("0.5 # a comment", "probe") == 0.5  # as rcl reads -p x:=0.5 # ...
    with pytest.raises(ParameterError, match="run.seed"):
        parse_set(["run.seed=1e3"])  # a double for an integer parameter, as a node would refuse it


@pytest.mark.parametrize("prefix", ["##", "1abc", "a b", "~x", "{node}", "/a/", "a//b", "/"])
def test_replay_topic_prefix(prefix: str) -> None:
    code, _, stderr = run_cli("replay", str(BAG), "--topic-prefix", prefix)
    assert_one_line_error(code, stderr, "--topic-prefix", repr(prefix))


@pytest.mark.parametrize("rate", ["1e-300", "0", "-1", "nan", "inf", "1e6"])
def test_replay_rate(rate: str) -> None:
    code, _, stderr = run_cli("replay", str(BAG), "--rate", rate)
    assert_one_line_error(code, stderr, "--rate", "expected a finite number in [0.001, 1000]")


def test_replay_other_arguments(tmp_path: Path) -> None:
    code, _, stderr = run_cli("replay", str(BAG), "--wait-for-subscribers", "-1")
    assert_one_line_error(code, stderr, "--wait-for-subscribers -1")
    code, _, stderr = run_cli("replay", str(BAG), "--topics", "/fso/beam position")
    assert_one_line_error(code, stderr, "--topics '/fso/beam position'")
    code, _, stderr = run_cli("replay", str(tmp_path / "nothing"))
    assert_one_line_error(code, stderr, exit_code=5)


def test_simulate_bounds(tmp_path: Path) -> None:
    csv = tmp_path / "run.csv"
    code, _, stderr = run_cli("simulate", "--steps", str(10**8), "--csv", str(csv))
    assert_one_line_error(code, stderr, f"--steps {10**8}", f"at most {MAX_RECORDED_STEPS} steps")
    code, _, stderr = run_cli("simulate", "--steps", str(10**12))
    assert_one_line_error(code, stderr, f"--steps {10**12}", "expected an integer in [1, 1000000000]")
    code, _, stderr = run_cli("simulate", "--steps", str(10**9), "--runs", "100")
    assert_one_line_error(code, stderr, f"over the limit of {MAX_SAMPLE_STEPS:.0e}")
    code, _, stderr = run_cli("simulate", "--steps", "1e8")
    assert_one_line_error(code, stderr, "--steps", "'1e8'")
    code, _, stderr = run_cli("simulate", "--runs", "0")
    assert_one_line_error(code, stderr, "--runs 0", f"[1, {MAX_RUNS}]")
    code, _, stderr = run_cli("simulate", "--steps", "1", "--runs", str(10**10))
    assert_one_line_error(code, stderr, f"--runs {10**10}", f"[1, {MAX_RUNS}]")
    code, _, stderr = run_cli("simulate", "--seed", "-3")
    assert_one_line_error(code, stderr, "--seed -3")
    assert not csv.exists()


def test_simulate_csv_paths(tmp_path: Path) -> None:
    for target, fragment in ((tmp_path / "missing" / "x.csv", "does not exist"), (tmp_path, "is a directory")):
        code, _, stderr = run_cli("simulate", "--steps", "10", "--csv", str(target))
        assert_one_line_error(code, stderr, f"--csv {target}", fragment)
    # the limit is not too strict: the largest allowed CSV-sized run is accepted (checked without running it)
    from argparse import Namespace

    from fso_ros.cli import check_simulate_arguments

    check_simulate_arguments(Namespace(steps=MAX_RECORDED_STEPS, seed=None, runs=1, csv=str(tmp_path / "ok.csv")),
                             10000)


def test_launch_paths_and_numbers(tmp_path: Path) -> None:
    a_file = tmp_path / "file"
    a_file.write_text("x")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    cases = [
        (["--bag", str(a_file)], f"--bag {a_file}: exists and is not a directory"),
        (["--bag", str(tmp_path / "full")], "directory exists and is not empty"),
        (["--bag", str(a_file / "sub")], f"{a_file} is not a directory"),
        (["--run-dir", str(a_file)], f"--run-dir {a_file}: exists and is not a directory"),
        (["--run-dir", str(tmp_path / "a\nb")], "control character"),
        (["--match-timeout", "nan"], "--match-timeout nan"),
        (["--match-timeout", "-1"], "--match-timeout -1.0"),
        (["--domain-id", "500"], "--domain-id 500"),
        (["--duration", "1e300"], "--duration 1e+300"),
        (["--duration", "nan"], "--duration nan"),
        (["--steps", "0"], "--steps 0 is invalid: expected an integer in [1, 1000000000]"),
        (["--steps", str(10**12)], f"--steps {10**12} is invalid"),
        (["--seed", "-1"], "--seed -1 is invalid"),
        (["--set", "run.steps=1000000000000"], "'run.steps' = 1000000000000 is invalid"),
    ]
    for extra, fragment in cases:
        run_dir = ["--run-dir", str(tmp_path / "run")] if "--run-dir" not in extra else []
        code, _, stderr = run_cli("launch", "--params", str(PAPER), *run_dir, *extra)
        assert_one_line_error(code, stderr, fragment)
    assert not (tmp_path / "run").exists()


def test_reproduce_out_must_be_a_directory(tmp_path: Path) -> None:
    a_file = tmp_path / "file"
    a_file.write_text("x")
    code, _, stderr = run_cli("reproduce", "--out", str(a_file))
    assert_one_line_error(code, stderr, f"--out {a_file}: exists and is not a directory")


def test_real_entry_point_one_line(tmp_path: Path) -> None:
    """`python -m fso_ros.cli`: a non-UTF-8 file and an argparse error, each one line, exit 2."""
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(b"\x80\x81/**:\n")
    for args, fragment in ((["design", "--params", str(bad)], "is not UTF-8 text"),
                           (["simulate", "--steps", "ten"], "argument --steps: invalid int value: 'ten'")):
        proc = subprocess.run([sys.executable, "-m", "fso_ros.cli", *args], capture_output=True, text=True,
                              timeout=60, cwd=REPO)
        assert_one_line_error(proc.returncode, proc.stderr, fragment)

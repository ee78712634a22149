"""Tests of fso_ros.config: the scenario schema, config/paper.yaml and the refusal of invalid files.

References: the schema defaults in ``fso_ros.config.PARAMETERS`` and the YAML text of
``config/paper.yaml`` are two independent statements of the paper scenario (one is Python, the
other a hand-written parameter file), so comparing them can fail. Each invalid case names the
parameter and, where the schema defines it, the allowed range (``ParameterSpec.range_text()``);
the cross-parameter rule region_p < x* comes from docs/model.md Sec. 3 (H is infinite where x^p <= 0).
"""

from __future__ import annotations

import concurrent.futures
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from fso_ros.config import (
    NODE_NAMES,
    PARAMETERS,
    load_parameters,
    load_scenario,
    parameter_table_markdown,
    read_parameter_file,
)
from fso_ros.errors import ParameterError

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "config" / "paper.yaml"
SOURCE_WORDS = ("paper", "assumption", "run option", "brief", "measured")


def _write(tmp_path: Path, body: str, name: str = "bad.yaml") -> Path:
    path = tmp_path / name
    path.write_text(body, encoding="utf-8")
    return path


def _one(section: str, key: str, value_text: str) -> str:
    """A parameter file that sets one nested key (``section.key``) to the raw YAML ``value_text``."""
    return f"/**:\n  ros__parameters:\n    {section}:\n      {key}: {value_text}\n"


# ------------------------------------------------------------------------------------------------
# config/paper.yaml
# ------------------------------------------------------------------------------------------------
def test_paper_yaml_equals_schema_defaults() -> None:
    """The file and the schema defaults are the same scenario, and the file sets every parameter."""
    sections = read_parameter_file(PAPER)
    assert set(sections) == {"/**"}
    assert set(sections["/**"]) == set(PARAMETERS), "paper.yaml must set every parameter explicitly"
    loaded = load_parameters(PAPER)
    defaults = {name: spec.default for name, spec in PARAMETERS.items()}
    assert set(loaded) == set(defaults)
    for name, default in defaults.items():
        assert type(loaded[name]) is type(default), name
        assert loaded[name] == default, f"{name}: paper.yaml {loaded[name]!r} != schema default {default!r}"
    assert load_scenario(PAPER) == load_scenario(None)
    assert load_scenario(PAPER).values == load_scenario(None).values


def _leaf_lines(text: str) -> list[tuple[str, str, str]]:
    """(dotted key, value text, comment) of every YAML line that sets a value, by indentation."""
    stack: list[tuple[int, str]] = []
    leaves = []
    pattern = re.compile(r"^(?P<indent>\s*)(?P<key>[^\s:#][^:#]*?):(?P<rest>.*)$")
    for line in text.splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        match = pattern.match(line)
        assert match, f"unexpected line in paper.yaml: {line!r}"
        indent = len(match["indent"])
        while stack and stack[-1][0] >= indent:
            stack.pop()
        rest = match["rest"]
        value, _, comment = rest.partition("#")
        if value.strip():
            names = [key for _, key in stack if key not in ("/**", "ros__parameters")]
            leaves.append((".".join(names + [match["key"]]), value.strip(), comment.strip()))
        else:
            stack.append((indent, match["key"]))
    return leaves


def test_every_paper_yaml_value_states_its_source() -> None:
    """Every key that sets a value carries a trailing comment naming its source."""
    text = PAPER.read_text(encoding="utf-8")
    leaves = _leaf_lines(text)
    # The text parser found exactly the keys the YAML loader found (so no key escapes the check).
    flat = read_parameter_file(PAPER)["/**"]
    assert sorted(name for name, _, _ in leaves) == sorted(flat)
    for name, value, comment in leaves:
        assert comment, f"{name}: {value} has no trailing comment"
        assert any(word in comment.lower() for word in SOURCE_WORDS), (
            f"{name}: comment {comment!r} names none of {SOURCE_WORDS}")


def test_parameter_table_lists_every_parameter() -> None:
    table = parameter_table_markdown()
    rows = [line for line in table.splitlines()[2:] if line.startswith("| `")]
    names = [re.match(r"\| `([^`]+)`", row)[1] for row in rows]
    assert names == list(PARAMETERS)
    for spec, row in zip(PARAMETERS.values(), rows):
        assert spec.range_text() in row
        assert spec.source in row


# ------------------------------------------------------------------------------------------------
# Invalid parameter files
# ------------------------------------------------------------------------------------------------
def _range(name: str) -> str:
    return PARAMETERS[name].range_text()


#: (id, file text, parameter name that must appear, further substrings that must appear)
INVALID = [
    ("sigma2-zero", _one("channel", "sigma2", "0.0"), "channel.sigma2", [_range("channel.sigma2")]),
    ("sigma2-negative", _one("channel", "sigma2", "-0.038"), "channel.sigma2", [_range("channel.sigma2")]),
    ("tau_c-zero", _one("channel", "tau_c", "0.0"), "channel.tau_c", [_range("channel.tau_c")]),
    ("tau_c-negative", _one("channel", "tau_c", "-0.1"), "channel.tau_c", [_range("channel.tau_c")]),
    ("dt-zero", _one("sampling", "dt", "0.0"), "sampling.dt", [_range("sampling.dt")]),
    ("dt-negative", _one("sampling", "dt", "-0.001"), "sampling.dt", [_range("sampling.dt")]),
    ("a_l-plus-one", _one("aperture", "a_l", "1.0"), "aperture.a_l", [_range("aperture.a_l")]),
    ("a_l-minus-one", _one("aperture", "a_l", "-1.0"), "aperture.a_l", [_range("aperture.a_l")]),
    ("a_l-unstable", _one("aperture", "a_l", "1.01"), "aperture.a_l", [_range("aperture.a_l")]),
    ("region-empty", _one("synthesis", "region_p", "0.0"), "synthesis.region_p", [_range("synthesis.region_p")]),
    ("region-negative", _one("synthesis", "region_p", "-1.0"), "synthesis.region_p",
     [_range("synthesis.region_p")]),
    # x* = I0 = 4 mm for the paper drift: a half-width of 4 mm reaches x^p = 0 (docs/model.md Sec. 3).
    ("region-reaches-zero", _one("synthesis", "region_p", "4.0"), "synthesis.region_p",
     ["x^p > 0", "x* = 4 mm"]),
    ("region-beyond-zero", _one("synthesis", "region_p", "6.5"), "synthesis.region_p", ["x* = 4 mm"]),
    ("unknown-key", _one("channel", "sigma3", "0.038"), "channel.sigma3", ["unknown parameter", "channel.sigma2"]),
    ("unknown-top-key", "/**:\n  ros__parameters:\n    gain: 1.0\n", "gain", ["unknown parameter"]),
    ("unknown-section", "talker:\n  ros__parameters:\n    channel:\n      sigma2: 0.038\n", "talker",
     ["unknown section", *NODE_NAMES]),
    ("string-for-float", _one("channel", "sigma2", "'0.038'"), "channel.sigma2", [_range("channel.sigma2")]),
    ("word-for-float", _one("channel", "tau_c", "fast"), "channel.tau_c", [_range("channel.tau_c")]),
    ("float-for-int", _one("run", "seed", "1.5"), "run.seed", [_range("run.seed")]),
    ("integral-float-for-int", _one("run", "steps", "100.0"), "run.steps", [_range("run.steps")]),
    ("bool-for-float", _one("channel", "tau_c", "true"), "channel.tau_c", [_range("channel.tau_c")]),
    # ROS 2 parameters are typed: an integer is not a double (and the nodes would refuse it).
    ("int-for-float", _one("channel", "tau_c", "1"), "channel.tau_c", [_range("channel.tau_c"), "1.0"]),
    ("ints-in-gain", _one("control", "fixed_gain", "[1, 0]"), "control.fixed_gain",
     [_range("control.fixed_gain")]),
    ("bool-for-int", _one("feedback", "latency_steps", "false"), "feedback.latency_steps",
     [_range("feedback.latency_steps")]),
    ("int-for-bool", _one("control", "open_loop", "1"), "control.open_loop", [_range("control.open_loop")]),
    ("bad-choice", _one("channel", "drift", "gaussian"), "channel.drift", [_range("channel.drift")]),
    ("nan-float", _one("channel", "sigma2", ".nan"), "channel.sigma2", [_range("channel.sigma2")]),
    ("inf-float", _one("channel", "tau_c", ".inf"), "channel.tau_c", [_range("channel.tau_c")]),
    ("minus-inf-float", _one("sampling", "dt", "-.inf"), "sampling.dt", [_range("sampling.dt")]),
    ("inf-int", _one("run", "steps", ".inf"), "run.steps", [_range("run.steps")]),
    ("nan-in-gain", _one("control", "fixed_gain", "[.nan, -0.019]"), "control.fixed_gain",
     [_range("control.fixed_gain")]),
    ("gain-too-short", _one("control", "fixed_gain", "[0.275]"), "control.fixed_gain",
     [_range("control.fixed_gain")]),
    ("gain-too-long", _one("control", "fixed_gain", "[0.275, -0.019, 0.0]"), "control.fixed_gain",
     [_range("control.fixed_gain")]),
    ("gain-scalar", _one("control", "fixed_gain", "0.275"), "control.fixed_gain", [_range("control.fixed_gain")]),
    ("b_p-zero", _one("channel", "b_p", "0.0"), "channel.b_p", ["non-zero"]),
    ("probability-one", _one("feedback", "drop_probability", "1.0"), "feedback.drop_probability",
     [_range("feedback.drop_probability")]),
]

#: The cases also run through the command line (one per category of the brief; each costs a process).
CLI_CASES = ("sigma2-zero", "tau_c-negative", "dt-zero", "a_l-plus-one", "a_l-minus-one", "region-empty",
             "region-reaches-zero", "unknown-key", "unknown-section", "string-for-float", "float-for-int",
             "bool-for-float", "nan-float", "inf-float", "gain-too-short")


@pytest.mark.parametrize("case_id, text, name, fragments", INVALID, ids=[case[0] for case in INVALID])
def test_invalid_file_raises_parameter_error(tmp_path: Path, case_id: str, text: str, name: str,
                                             fragments: list[str]) -> None:
    path = _write(tmp_path, text)
    yaml.safe_load(text)  # the case is valid YAML: the refusal comes from the schema, not the parser
    with pytest.raises(ParameterError) as info:
        load_scenario(path)
    message = str(info.value)
    assert info.value.exit_code == 2
    assert "\n" not in message
    assert f"'{name}'" in message, message
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"


def test_valid_edge_values_are_accepted(tmp_path: Path) -> None:
    """The open/closed ends of the ranges: the largest allowed values pass (so the checks are not too strict)."""
    text = ("/**:\n  ros__parameters:\n    channel:\n      sigma2: 1.0\n    aperture:\n      a_l: -0.999\n"
            "    synthesis:\n      region_p: 3.999\n    feedback:\n      latency_steps: 20\n"
            "      drop_probability: 0.0\n    run:\n      seed: 0\n")
    scenario = load_scenario(_write(tmp_path, text, "ok.yaml"))
    assert scenario.channel.sigma2 == 1.0
    assert scenario.aperture.a_l == -0.999
    assert scenario.feedback.latency_steps == 20
    # x* = I0 = 4 mm for the paper drift whatever sigma2 is, so a half-width of 3.999 mm stays inside x^p > 0.
    assert scenario.region_p == 3.999


def test_region_limit_follows_the_operating_point(tmp_path: Path) -> None:
    """With the 'lognormal' drift x* = I0 exp(-3 sigma^2 / 2) (docs/model.md Sec. 1), so 3.9 mm reaches x^p <= 0."""
    x_star = 4.0 * math.exp(-1.5 * 0.038)  # 3.77838 mm
    ok = _one("synthesis", "region_p", f"{x_star * 0.999:.6f}").replace(
        "    synthesis:", "    channel:\n      drift: lognormal\n    synthesis:")
    assert load_scenario(_write(tmp_path, ok, "ok.yaml")).region_p < x_star
    bad = ok.replace(f"{x_star * 0.999:.6f}", "3.9")
    with pytest.raises(ParameterError, match=r"synthesis\.region_p.*" + re.escape(f"x* = {x_star:.6g} mm")):
        load_scenario(_write(tmp_path, bad))


def _run_cli(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fso_ros.cli", "design", "--params", str(path)],
                          capture_output=True, text=True, timeout=120, cwd=REPO)


@pytest.fixture(scope="module")
def cli_results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, subprocess.CompletedProcess[str]]:
    """Run every CLI case once, a few processes at a time (each process spends ~1 s importing)."""
    directory = tmp_path_factory.mktemp("bad_params")
    paths = {}
    for case_id, text, _, _ in INVALID:
        if case_id in CLI_CASES:
            paths[case_id] = _write(directory, text, f"{case_id}.yaml")
    with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
        futures = {case_id: pool.submit(_run_cli, path) for case_id, path in paths.items()}
        return {case_id: future.result() for case_id, future in futures.items()}


@pytest.mark.parametrize("case_id", CLI_CASES)
def test_invalid_file_through_cli(cli_results: dict[str, subprocess.CompletedProcess[str]], case_id: str) -> None:
    """`fso design --params bad.yaml` exits 2 with one line on stderr and no traceback."""
    _, _, name, fragments = next(case for case in INVALID if case[0] == case_id)
    proc = cli_results[case_id]
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ""
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("fso: error: ")
    assert f"'{name}'" in lines[0]
    for fragment in fragments:
        assert fragment in lines[0]

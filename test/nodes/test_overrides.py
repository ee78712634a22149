"""Where an override came from and what it most likely meant (pure functions; no ROS graph)."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from fso_ros.errors import ParameterError  # noqa: E402
from fso_ros.config import nearest_parameter as nearest_name  # noqa: E402
from fso_ros.ros.args import check_parameter_overrides, command_line_parameters, file_parameter_sections, graph_parameter_names, wants_help  # noqa: E402
from fso_ros.ros.node import FsoNode  # noqa: E402


def test_command_line_parameters_and_help_flag() -> None:
    argv = ["node", "--ros-args", "-p", "run.mode:=realtime", "--param", "mode:=x", "-r", "a:=b", "--",
            "-p", "outside:=1", "--ros-args", "-p", "run.steps:=5"]
    assert command_line_parameters(argv) == {"run.mode", "mode", "run.steps"}
    assert wants_help(["node", "--help"]) and wants_help(["node", "-h", "--ros-args", "-p", "a:=1"])
    assert not wants_help(["node", "--ros-args", "--help"])  # an argument of ROS, not of the node


def test_nearest_name() -> None:
    names = graph_parameter_names()
    assert nearest_name("mode", names) == "run.mode"
    assert nearest_name("chanel.sigma2", names) == "channel.sigma2"
    assert nearest_name("run.step", names) == "run.steps"
    assert nearest_name("sigma", names) == "channel.sigma2"
    assert nearest_name("zzzzzz", names) is None


def test_shared_section_against_the_union_own_section_and_p_against_the_node(tmp_path: Path) -> None:
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    bag_dir: /x\n    run: {steps: 3}\n"
                 "receiving_aperture:\n  ros__parameters:\n    rate: 2.0\n"
                 "other_node:\n  ros__parameters:\n    whatever: 1\n")
    argv = ["receiving_aperture", "--ros-args", "--params-file", str(f), "-p", "loop:=true"]
    shared, own = file_parameter_sections(argv, "receiving_aperture")
    assert shared == {"bag_dir", "run.steps"} and own == {"rate"}
    # bag_dir in '/**' is another node's parameter: fine
    check_parameter_overrides(FsoNode, "receiving_aperture", ["bag_dir", "run.steps", "use_sim_time",
                                                              "qos_overrides./fso/x.publisher.depth"], argv)
    for name in ("rate", "loop"):  # bag_replay's parameters, but given to this node alone
        with pytest.raises(ParameterError, match=f"unknown parameter '{name}'"):
            check_parameter_overrides(FsoNode, "receiving_aperture", [name], argv)
    with pytest.raises(ParameterError, match="did you mean 'run.mode'"):
        check_parameter_overrides(FsoNode, "receiving_aperture", ["mode"], ["n", "--ros-args", "-p", "mode:=x"])

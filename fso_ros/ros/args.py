"""A node's command line: ``--ros-args`` sections, parameter files and ``-p`` values checked before
rcl sees them, overrides of undeclared names refused, ``--help`` detected. No rclpy import."""

from __future__ import annotations

import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from fso_ros import config
from fso_ros.errors import ParameterError
from fso_ros.nodes.node_parameters import COMMON_PARAMETERS, RECORDER_PARAMETERS, REPLAY_PARAMETERS

if TYPE_CHECKING:
    from fso_ros.ros.node import FsoNode


#: Parameters rclpy declares on every node itself (Jazzy), and the prefix of QoS overrides.
ROS_OWN_PARAMETERS = ("use_sim_time", "start_type_description_service")
QOS_OVERRIDES_PREFIX = "qos_overrides."

#: The command line of this node process (set by :func:`set_node_args`; ``sys.argv`` otherwise).
_ARGS: list[str] | None = None


def set_node_args(argv: list[str]) -> None:
    """Record the command line of this node process (``run_node`` does, before building the node)."""
    global _ARGS
    _ARGS = list(argv)


def node_args() -> list[str]:
    """The command line of this node process."""
    return list(sys.argv if _ARGS is None else _ARGS)


def check_ros_arguments(argv: list[str]) -> None:
    """Check every ``--params-file`` and ``-p`` value of ``argv`` with the command-line tools' reader.

    rcl's parser accepts what :mod:`fso_ros.paramfile` refuses on purpose (duplicate keys and
    sections, node sections that disagree with ``/**``, tags, several documents), so the same
    reader runs here first: a node and ``fso design`` accept and refuse the same files, with the
    same one-line message. A value rcl cannot parse at all is refused here too, by the same rules,
    instead of a traceback from ``rclpy.init``.

    Raises
    ------
    ParameterError
        Naming the file (and line) or the ``-p`` argument.
    """
    from fso_ros.paramfile import parse_value_text, shown

    for flag, item in _ros_arg_pairs(argv, ("--params-file", "-p", "--param")):
        if flag == "--params-file":
            # names that are no scenario parameter are the node's to check (after rclpy.init, with the
            # nearest valid name): check_parameter_overrides
            config.read_parameter_file(item, other_names=lambda name: True)
        else:
            name, sep, text = item.partition(":=")
            if not sep or not name:
                raise ParameterError(f"-p {shown(item)}: expected NAME:=VALUE")
            value = parse_value_text(text, f"-p {shown(item)}")
            if name in config.PARAMETERS:
                config.validate_value(name, value)


def _ros_arg_pairs(argv: Iterable[str], flags: tuple[str, ...]) -> list[tuple[str, str]]:
    """(flag, value) of each of ``flags`` (e.g. ``-p``) inside the ``--ros-args ... [--]`` sections of a
    command line, in order; the value is the next token ('' after the last one)."""
    pairs: list[tuple[str, str]] = []
    in_ros_args = False
    tokens = iter(argv)
    for token in tokens:
        if token == "--ros-args":
            in_ros_args = True
        elif token == "--":
            in_ros_args = False
        elif in_ros_args and token in flags:
            pairs.append((token, next(tokens, "")))
    return pairs


def command_line_parameters(argv: Iterable[str]) -> set[str]:
    """Names set with ``-p NAME:=VALUE`` / ``--param NAME:=VALUE`` on a ROS command line."""
    return {value.split(":=", 1)[0] for _, value in _ros_arg_pairs(argv, ("-p", "--param")) if ":=" in value}


def file_parameter_sections(argv: Iterable[str], node_name: str) -> tuple[set[str], set[str]]:
    """(names in wildcard sections such as ``/**``, names in this node's own sections) of the
    parameter files (``--params-file``) on the command line. rcl has already parsed them (inside
    ``rclpy.init``); this only tells where a name came from. An unreadable file contributes nothing."""
    import yaml

    shared: set[str] = set()
    own: set[str] = set()
    for _, path in _ros_arg_pairs(argv, ("--params-file",)):
        try:
            document = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
        except (OSError, yaml.YAMLError):
            continue
        for section, body in document.items() if isinstance(document, Mapping) else ():
            params = body.get("ros__parameters") if isinstance(body, Mapping) else None
            if not isinstance(params, Mapping):
                continue
            names = set(config.flatten(params))
            if "*" in str(section):
                shared |= names
            elif str(section).rsplit("/", 1)[-1] == node_name:
                own |= names
    return shared, own


def graph_parameter_names() -> set[str]:
    """The union of every fso_ros node's parameters: what a shared ``/**`` section may hold."""
    return (set(ROS_OWN_PARAMETERS) | set(config.PARAMETERS)
            | {p.name for p in COMMON_PARAMETERS + RECORDER_PARAMETERS + REPLAY_PARAMETERS})


def check_parameter_overrides(cls: type[FsoNode], node_name: str, overrides: Iterable[str],
                              argv: Iterable[str]) -> None:
    """Refuse overrides (``-p``, ``--params-file``) of names this node does not declare.

    A name from ``-p`` or from this node's own section of a file must be one of the node's
    parameters; a name from a wildcard section (``/**``, shared by every node) one of any fso_ros
    node's. The names rclpy declares itself (``use_sim_time``, ``start_type_description_service``,
    ``qos_overrides.*``) stay allowed. Output parameters cannot be overridden.

    :raises ParameterError: naming the parameter and the nearest valid name.
    """
    argv = list(argv)
    declared = set(config.PARAMETERS) | {p.name for p in COMMON_PARAMETERS + cls.node_parameters}
    outputs = {name for name, _ in cls.output_parameters}
    unknown = sorted(n for n in overrides if n not in declared and n not in ROS_OWN_PARAMETERS
                     and not n.startswith(QOS_OVERRIDES_PREFIX))
    if not unknown:
        return
    cli = command_line_parameters(argv)
    shared, own = file_parameter_sections(argv, node_name)
    for name in unknown:
        if name in outputs:
            raise ParameterError(f"node '{node_name}': parameter '{name}' is a read-only output (the node sets it "
                                 "at start-up); it cannot be overridden")
        from_shared = name in shared and name not in cli and name not in own
        candidates = graph_parameter_names() if from_shared else declared
        if from_shared and name in candidates:
            continue  # another node's parameter in the shared section
        where = "the shared '/**' section" if from_shared else ("-p" if name in cli else "the parameters")
        hint = config.nearest_parameter(name, candidates)
        raise ParameterError(
            f"node '{node_name}': unknown parameter '{name}' (from {where})"
            + (f"; did you mean '{hint}'?" if hint else "")
            + f" ('{node_name} --help' lists the parameters)")


def wants_help(argv: list[str]) -> bool:
    """``-h``/``--help`` among the node's own arguments (before any ``--ros-args``)."""
    own = argv[1:argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    return "-h" in own or "--help" in own

"""What the ``fso`` command modules share: JSON output, the one-line argument parser, scenario arguments.

The parser module :mod:`fso_ros.cli` imports the command modules; a command module imports
this module, never :mod:`fso_ros.cli` (no import cycles). Pure: no ROS import.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from collections.abc import Mapping
from typing import Any, Sequence

import numpy as np

from fso_ros.errors import ParameterError


def jsonable(value: Any) -> Any:
    """``value`` as plain JSON data: numpy scalars and arrays as numbers and lists, non-finite floats as None.

    An object with an ``as_dict()`` method (the typed results of :mod:`fso_ros.analysis`) is
    converted through it.
    """
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    as_dict = getattr(value, "as_dict", None)
    if callable(as_dict) and not isinstance(value, type):
        return jsonable(as_dict())
    return value


def dumps(obj: Any, indent: int | None = 2) -> str:
    """One JSON document (:func:`jsonable` first: non-finite floats become null)."""
    return json.dumps(jsonable(obj), indent=indent, allow_nan=False)


def print_json(obj: Any) -> None:
    """Print one JSON object (non-finite floats become null) on stdout."""
    print(dumps(obj))


class OneLineArgumentParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (the contract of every fso error), exit 2."""

    def error(self, message: str) -> Any:
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


def params_path(args: argparse.Namespace) -> Path:
    """``--params`` or the packaged default parameters file."""
    from fso_ros.config import default_params_file

    return Path(args.params) if args.params else default_params_file()


def parse_set(items: Sequence[str]) -> dict[str, Any]:
    """``--set NAME=VALUE`` items, each value typed as rcl types ``-p NAME:=VALUE`` (:mod:`fso_ros.paramfile`)."""
    from fso_ros.config import validate_value
    from fso_ros.paramfile import parse_value_text, shown

    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ParameterError(f"--set {shown(item)}: expected NAME=VALUE")
        key, text = item.split("=", 1)
        key = key.strip()
        if key in out:
            raise ParameterError(f"--set {shown(item)}: parameter '{key}' is set twice")
        value = parse_value_text(text, f"--set {shown(item)}")
        out[key] = validate_value(key, value)
    return out


def scenario_from_args(args: argparse.Namespace) -> Any:
    """The scenario of ``--params`` with the ``--set`` overrides."""
    from fso_ros.config import load_scenario

    return load_scenario(params_path(args), overrides=parse_set(getattr(args, "set", None) or []))

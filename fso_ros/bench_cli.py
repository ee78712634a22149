"""``fso bench``: run bench/run.py of the checkout (the benchmarks are not installed with the package)."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path
from typing import Any

from fso_ros.errors import FsoError


def cmd_bench(args: argparse.Namespace) -> int:
    script = Path(__file__).resolve().parents[1] / "bench" / "run.py"
    if not script.is_file():
        raise FsoError("fso bench needs a source checkout (bench/run.py not found)")
    return subprocess.call([sys.executable, str(script), *args.bench_args])


def register(sub: Any) -> None:
    p = sub.add_parser("bench", help="run every benchmark (bench/run.py) and write bench/results.json")
    p.add_argument("bench_args", nargs=argparse.REMAINDER)
    p.set_defaults(func=cmd_bench)

"""The packed CDR equals rclpy's serialisation; the type hash equals Jazzy's std_msgs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fso_ros import cdr
from fso_ros.bag import _mcap
from fso_ros.bag._metadata import FLOAT64_TYPE_HASH

VALUES = [0.0, 1.5, -2.25, 1e300, -0.0, float("inf"), 3.141592653589793]

_CHILD = """
import sys
try:
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64
except Exception as exc:  # rclpy missing or broken: the test skips
    print("SKIP", type(exc).__name__, exc)
    sys.exit(0)
for v in [float(x) for x in sys.argv[1:]]:
    print(serialize_message(Float64(data=v)).hex())
"""


def _rclpy_serialise(values: list[float]) -> list[bytes]:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID="97")
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, *map(repr, values)],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    if proc.returncode != 0 or proc.stdout.startswith("SKIP"):
        pytest.skip(f"rclpy is not usable here: {proc.stdout.strip() or proc.stderr.strip()[-200:]}")
    return [bytes.fromhex(line) for line in proc.stdout.split()]


def test_cdr_payload_equals_rclpy() -> None:
    expected = _rclpy_serialise(VALUES)
    assert len(expected) == len(VALUES)
    for value, ref in zip(VALUES, expected):
        rec = _mcap.FLOAT64_RECORD.pack(
            0x05, _mcap.FLOAT64_BODY_LENGTH, 1, 0, 5, 6, cdr.CDR_LE_HEADER, value
        )
        payload = rec[9 + 22 :]
        assert len(ref) == 12  # 4-byte encapsulation + the double, no padding
        assert payload == ref


def test_type_hash_matches_installed_std_msgs() -> None:
    path = Path(sys.prefix) / "share" / "std_msgs" / "msg" / "Float64.json"
    if not path.is_file():
        pytest.skip("std_msgs type description not installed")
    hashes = json.loads(path.read_text())["type_hashes"]
    assert {"type_name": "std_msgs/msg/Float64", "hash_string": FLOAT64_TYPE_HASH} in hashes

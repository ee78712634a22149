"""Every process a test starts discovers only on this machine (helpers: fso_testutil.py).

The design cache (fso_ros.design_cache) of every test, and of every process a test starts, is a
temporary directory, never the user's: one per session for fixtures of wider scope, and one per
test (``tmp_path``) for the test itself, so no test sees another's designs. A test that wants the
cache sets ``FSO_ROS_DESIGN_CACHE`` itself.
"""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Iterator

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
_SESSION_CACHE = tempfile.mkdtemp(prefix="fso-design-cache-")
atexit.register(shutil.rmtree, _SESSION_CACHE, True)
os.environ["FSO_ROS_DESIGN_CACHE"] = _SESSION_CACHE
sys.path.insert(0, str(Path(__file__).resolve().parent))

from fso_testutil import no_leftovers  # noqa: E402,F401  (fixture)


@pytest.fixture(autouse=True)
def _private_design_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    directory = tmp_path / "design-cache"
    monkeypatch.setenv("FSO_ROS_DESIGN_CACHE", str(directory))
    yield directory

"""Every process a test starts discovers only on this machine (helpers: fso_testutil.py)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
sys.path.insert(0, str(Path(__file__).resolve().parent))

from fso_testutil import no_leftovers  # noqa: E402,F401  (fixture)

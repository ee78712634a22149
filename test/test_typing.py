"""The package is mypy-clean (the brief's style: typed code). mypy is pinned in requirements.txt."""

from __future__ import annotations

import subprocess
import sys

import pytest
from fso_testutil import REPO

pytest.importorskip("mypy")


def test_package_is_mypy_clean() -> None:
    # The brief's own type check, with mypy's default incremental cache (.mypy_cache in the repository,
    # git-ignored): mypy re-checks every module whose source, options or mypy version changed, so a warm
    # cache gives the verdict a cold one does, in a few seconds instead of ~45 s (numpy's and rclpy's
    # stubs are the cost, and they do not change between runs).
    proc = subprocess.run([sys.executable, "-m", "mypy", "--ignore-missing-imports", "--cache-dir",
                           str(REPO / ".mypy_cache"), "fso_ros"], cwd=REPO, capture_output=True, text=True,
                          timeout=300, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Success: no issues found" in proc.stdout

"""The package is mypy-clean (the brief's style: typed code). mypy is pinned in requirements.txt."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from fso_testutil import REPO

pytest.importorskip("mypy")


def test_package_is_mypy_clean(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "mypy", "--ignore-missing-imports", "--cache-dir",
                           str(tmp_path / "cache"), "fso_ros"], cwd=REPO, capture_output=True, text=True,
                          timeout=300, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Success: no issues found" in proc.stdout

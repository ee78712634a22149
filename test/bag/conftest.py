"""Fixtures of the bag tests."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
if str(REPO_ROOT) not in sys.path:  # allow `pytest test/bag` without installing the package
    sys.path.insert(0, str(REPO_ROOT))

from bag_helpers import Expected, write_bag  # noqa: E402


@dataclass(frozen=True)
class SmallBag:
    directory: Path
    expected: Expected


@pytest.fixture(scope="session")
def small_bag(tmp_path_factory: pytest.TempPathFactory) -> SmallBag:
    """A finished bag of 3,000 messages in 4 KiB chunks (about 30 chunks). Do not modify."""
    directory = tmp_path_factory.mktemp("bags") / "small"
    return SmallBag(directory, write_bag(directory, 3_000))

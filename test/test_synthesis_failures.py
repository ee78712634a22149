"""`fso design` on inputs whose LMI cannot be certified: exit code 3, the cause and a hint, never a K."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from fso_testutil import PAPER, REPO


@pytest.mark.parametrize("region", ["3.9", "3.9999"])
def test_a_region_so_wide_that_H_explodes_fails_with_exit_3(tmp_path: Path, region: str) -> None:
    # x* = I0 = 4 mm: near x^p = 0 the drift ln(x/I0)/x blows up, so H grows without bound as region_p -> 4
    params = tmp_path / "wide.yaml"
    params.write_text(PAPER.read_text().replace("region_p: 2.0 ", f"region_p: {region} "))
    proc = subprocess.run([sys.executable, "-m", "fso_ros.cli", "design", "--params", str(params), "--json"],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3, proc.stderr
    assert proc.stdout == ""  # no K is printed
    assert "hint" in proc.stderr and "synthesis.region_p" in proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_a_moderately_wide_region_still_certifies(tmp_path: Path) -> None:
    # region_p = 3 mm gives H ~ 0.078 < 1: feasible and verified, with a larger epsilon than at 2 mm
    import json

    eps = {}
    for region in ("2.0", "3.0"):
        params = tmp_path / f"r{region}.yaml"
        params.write_text(PAPER.read_text().replace("region_p: 2.0 ", f"region_p: {region} "))
        proc = subprocess.run([sys.executable, "-m", "fso_ros.cli", "design", "--params", str(params), "--json"],
                              cwd=REPO, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        out = json.loads(proc.stdout)
        assert out["verification"]["scaled_hinf_norm"] <= 1 + 1e-6
        eps[region] = out["epsilon"]
    assert eps["3.0"] > eps["2.0"]

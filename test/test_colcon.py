"""The ament side: ``colcon build`` produces what ``ros2 run fso_ros <node>`` uses, and it runs."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from fso_testutil import REPO

NODES = ("transmitter_channel", "receiving_aperture", "photodetector_feedback", "hinf_controller",
         "mcap_recorder", "bag_replay")


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    colcon = Path(sys.executable).with_name("colcon")
    if not colcon.exists():
        pytest.skip("colcon is not installed in this environment")
    ws = tmp_path_factory.mktemp("ws")
    src = ws / "src" / "fso_ros"
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                           capture_output=True, text=True, check=True).stdout.split()
    for name in files:
        if not (REPO / name).is_file():
            continue
        target = src / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / name, target)
    proc = subprocess.run([str(colcon), "build"], cwd=ws, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return ws / "install"


def _env(install: Path) -> dict[str, str]:
    env = dict(os.environ)
    site = next((install / "fso_ros" / "lib").glob("python3*/site-packages"))
    env["PYTHONPATH"] = str(site)
    env["AMENT_PREFIX_PATH"] = str(install / "fso_ros")
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = "97"
    return env


def test_colcon_installs_every_node_and_the_ament_marker(colcon_install: Path) -> None:
    lib = colcon_install / "fso_ros" / "lib" / "fso_ros"
    for node in NODES:
        assert (lib / node).is_file() and os.access(lib / node, os.X_OK), node
    assert (colcon_install / "fso_ros" / "share" / "ament_index" / "resource_index" / "packages" / "fso_ros").is_file()
    assert (colcon_install / "fso_ros" / "share" / "fso_ros" / "config" / "paper.yaml").is_file()
    assert (colcon_install / "fso_ros" / "share" / "fso_ros" / "package.xml").is_file()


def test_built_executables_run(colcon_install: Path, tmp_path: Path) -> None:
    env = _env(colcon_install)
    lib = colcon_install / "fso_ros" / "lib" / "fso_ros"
    # The installed package is the one imported (not the checkout).
    where = subprocess.run([sys.executable, "-c", "import fso_ros; print(fso_ros.__file__)"], env=env,
                           cwd=tmp_path, capture_output=True, text=True, check=True).stdout
    assert str(colcon_install) in where
    # A node started as `ros2 run fso_ros transmitter_channel --ros-args ...` would be: it validates its
    # parameters (from the installed share/fso_ros/config/paper.yaml) and refuses a bad one with exit 2.
    params = colcon_install / "fso_ros" / "share" / "fso_ros" / "config" / "paper.yaml"
    proc = subprocess.run([str(lib / "transmitter_channel"), "--ros-args", "--params-file", str(params),
                           "-p", "channel.tau_c:=-1.0"], env=env, cwd=tmp_path, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "channel.tau_c" in proc.stderr
    # The installed `fso` finds the installed config through the ament index and designs the controller.
    proc = subprocess.run([str(lib / "fso"), "design", "--json"], env=env, cwd=tmp_path, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert '"epsilon"' in proc.stdout

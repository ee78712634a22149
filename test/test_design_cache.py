"""The design cache: cached equals fresh, tampered entries are rejected, the cached start needs neither
cvxpy nor scipy, concurrent writers leave a valid entry, the directory override works.

conftest.py gives every test its own temporary cache directory (``FSO_ROS_DESIGN_CACHE``)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import multiprocessing
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fso_ros import design_cache
from fso_ros.config import load_scenario
from fso_ros.design import design, design_delay_aware, design_min_epsilon, min_epsilon_gain, resolve_law
from fso_ros.models.plant import augmented_plant, delay_augmented

REPO = Path(__file__).resolve().parents[1]
PARAMS = REPO / "config" / "paper.yaml"


def scenario_at(latency: int, **synthesis: Any) -> Any:
    sc = load_scenario(PARAMS)
    sc = dataclasses.replace(sc, feedback=dataclasses.replace(sc.feedback, latency_steps=latency))
    return dataclasses.replace(sc, **synthesis) if synthesis else sc


def only_entry(directory: Path, kind: str) -> Path:
    entries = sorted(directory.glob(f"{kind}-*.json"))
    assert len(entries) == 1, entries
    return entries[0]


def rewrite(path: Path, change: Any, fix_digest: bool = True) -> None:
    entry = json.loads(path.read_text())
    change(entry)
    if fix_digest:  # a consistent forgery: only the re-verification can refuse it
        body = {"key": entry["key"], "result": entry["result"]}
        entry["digest"] = hashlib.sha256(design_cache._canonical(body)).hexdigest()
    path.write_text(json.dumps(entry))


def scale_array(record: dict[str, Any], factor: float, index: int | None = None) -> None:
    values = [float.fromhex(v) for v in record["hex"]]
    for i in range(len(values)) if index is None else [index]:
        values[i] *= factor
    record["hex"] = [float(v).hex() for v in values]


@pytest.mark.parametrize("latency", [0, 2])
def test_cached_equals_fresh(latency: int, _private_design_cache: Path) -> None:
    sc = scenario_at(latency)
    fresh = design(sc)
    assert (fresh.min_epsilon.source, fresh.delay_aware.source) == ("solver", "solver")
    assert len(list(_private_design_cache.glob("*.json"))) == 2
    cached = design(sc)
    assert (cached.min_epsilon.source, cached.delay_aware.source) == ("cache", "cache")
    for a, b in ((fresh.min_epsilon, cached.min_epsilon), (fresh.delay_aware, cached.delay_aware)):
        assert_allclose(b.K, a.K, rtol=1e-9, atol=0)
        assert_allclose(b.certificate.epsilon, a.certificate.epsilon, rtol=1e-9)
        assert_allclose(b.certificate.delta, a.certificate.delta, rtol=1e-9)
        assert_allclose(b.certificate.Y, a.certificate.Y, rtol=1e-9, atol=0)
        for name, value in a.certificate.verification.as_dict().items():
            assert_allclose(b.certificate.verification.as_dict()[name], value, rtol=1e-9, atol=1e-15)
        assert b.delay_margin_steps == a.delay_margin_steps
        assert_allclose(b.predicted_var, a.predicted_var, rtol=1e-9)
        assert b.certificate.status == a.certificate.status and b.certificate.solver == a.certificate.solver
    g, h = fresh.delay_aware_gain, cached.delay_aware_gain
    for name in ("K", "K_x", "rho", "predicted_var", "reference_var", "extra_latency_var",
                 "closed_loop_spectral_radius"):
        assert_allclose(getattr(h, name), getattr(g, name), rtol=1e-9, atol=0)
    assert h.delay_margin_steps == g.delay_margin_steps
    # the JSON says where a design came from
    assert fresh.delay_aware.as_dict()["source"] == "solver" and cached.delay_aware.as_dict()["source"] == "cache"
    law = resolve_law(sc)
    assert law.source == "cache" and law.describe()["source"] == "cache"


def _k_up(entry: dict[str, Any]) -> None:
    scale_array(entry["result"]["certificate"]["K"], 1.01, 0)


def _y_up(entry: dict[str, Any]) -> None:
    scale_array(entry["result"]["certificate"]["Y"], 1.05)


def _frame_y_up(entry: dict[str, Any]) -> None:
    record = entry["result"]["certificate"]
    scale_array(record["frame_Y"] if "frame_Y" in record else record["Y"], 1.05)


def _epsilon_down(entry: dict[str, Any]) -> None:
    record = entry["result"]["certificate"]
    record["epsilon"] = (float.fromhex(record["epsilon"]) * 0.99).hex()


def _margin(entry: dict[str, Any]) -> None:
    entry["result"]["delay_margin_steps"] += 3


TAMPERING = {
    "K changed (digest forged)": (_k_up, True, "re-verification"),
    "Y (P = Y^-1) changed (digest forged)": (_y_up, True, "Y"),
    "certificate's own Y changed (digest forged)": (_frame_y_up, True, "re-verification"),
    "epsilon lowered (digest forged)": (_epsilon_down, True, "re-verification"),
    "delay margin changed (digest forged)": (_margin, True, "delay margin"),
    "K changed, digest stale": (_k_up, False, "digest"),
}


@pytest.mark.parametrize("kind", ["min_epsilon", "delay_aware"])
@pytest.mark.parametrize("name", list(TAMPERING))
def test_tampered_entry_is_rejected_and_redesigned(kind: str, name: str, _private_design_cache: Path,
                                                   caplog: pytest.LogCaptureFixture) -> None:
    sc = scenario_at(0)
    make = (lambda: design_min_epsilon(sc)) if kind == "min_epsilon" else (lambda: design_delay_aware(sc)[0])
    fresh = make()
    path = only_entry(_private_design_cache, kind)
    change, fix_digest, reason = TAMPERING[name]
    rewrite(path, change, fix_digest)
    with caplog.at_level(logging.WARNING, logger="fso_ros.design_cache"):
        again = make()
    assert again.source == "solver", "a tampered entry was used"
    assert any("rejected" in r.getMessage() and reason in r.getMessage() for r in caplog.records), caplog.text
    assert_allclose(again.K, fresh.K, rtol=1e-9)
    # the fresh design overwrote the entry: the next start uses it again
    assert make().source == "cache"


def test_tampered_delay_aware_gain_is_rejected(_private_design_cache: Path,
                                                caplog: pytest.LogCaptureFixture) -> None:
    # K_x no longer generates K = K_x [A^L, ..., B]: refused even though the certificate of K is intact
    sc = scenario_at(2)
    design_delay_aware(sc)
    path = only_entry(_private_design_cache, "delay_aware")
    rewrite(path, lambda e: scale_array(e["result"]["gain"]["K_x"], 1.001))
    with caplog.at_level(logging.WARNING, logger="fso_ros.design_cache"):
        assert design_delay_aware(sc)[0].source == "solver"
    assert "predictor" in caplog.text


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty", "wrong key"])
def test_damaged_or_foreign_entry_is_rejected(damage: str, _private_design_cache: Path,
                                              caplog: pytest.LogCaptureFixture) -> None:
    sc = scenario_at(0)
    fresh = design_min_epsilon(sc)
    path = only_entry(_private_design_cache, "min_epsilon")
    text = path.read_bytes()
    if damage == "truncated":
        path.write_bytes(text[: len(text) // 2])
    elif damage == "garbage":
        path.write_bytes(bytes(range(256)) * 8)
    elif damage == "empty":
        path.write_bytes(b"")
    else:
        # a genuine, valid entry of another plant (a smaller region: another H) under this plant's name
        other = dataclasses.replace(sc, region_p=1.0)
        other_made = design_min_epsilon(other)
        other_path = [p for p in _private_design_cache.glob("min_epsilon-*.json") if p != path][0]
        os.replace(other_path, path)
        assert not np.allclose(other_made.K, fresh.K)
    with caplog.at_level(logging.WARNING, logger="fso_ros.design_cache"):
        again = design_min_epsilon(sc)
    assert again.source == "solver"
    assert "rejected" in caplog.text
    if damage == "wrong key":
        assert "stored key differs" in caplog.text
    assert_allclose(again.K, fresh.K, rtol=1e-9)
    assert design_min_epsilon(sc).source == "cache"


def test_key_covers_every_input() -> None:
    sc = scenario_at(0)
    plant = augmented_plant(sc)
    base = design_cache.design_key("min_epsilon", plant, 0, "CLARABEL")
    assert base == design_cache.design_key("min_epsilon", augmented_plant(sc), 0, "CLARABEL")
    H = plant.H.copy()
    H[0, 0] = np.nextafter(H[0, 0], 1.0)  # one ulp of H is another plant
    variants = [
        design_cache.design_key("min_epsilon", dataclasses.replace(plant, H=H), 0, "CLARABEL"),
        design_cache.design_key("min_epsilon", plant, 1, "CLARABEL"),
        design_cache.design_key("min_epsilon", plant, 0, "SCS"),
        design_cache.design_key("delay_aware", plant, 0, "CLARABEL", design_cache.delay_aware_params(1, 4.0)),
    ]
    digests = {design_cache.key_digest(k) for k in [base] + variants}
    assert len(digests) == 5
    a = design_cache.delay_aware_params(1, 4.0)
    assert a != design_cache.delay_aware_params(2, 4.0) and a != design_cache.delay_aware_params(1, 4.5)
    assert set(base["versions"]) == set(design_cache.VERSIONED) and base["fso_ros"]


def test_installed_versions_match_importlib_metadata() -> None:
    from importlib import metadata

    names = design_cache.VERSIONED + ("pyyaml", "not-a-package-fso")
    found = design_cache.installed_versions(names)
    for name in names:
        try:
            expected: str | None = metadata.version(name)
        except metadata.PackageNotFoundError:
            expected = None
        assert found[name] == expected, name


def test_cache_directory_override(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(design_cache.ENV_VAR)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert design_cache.cache_dir() == tmp_path / "xdg" / "fso_ros" / "designs"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert design_cache.cache_dir() == tmp_path / "home" / ".cache" / "fso_ros" / "designs"
    for off in ("off", "OFF", "none", "0", ""):
        monkeypatch.setenv(design_cache.ENV_VAR, off)
        assert design_cache.cache_dir() is None
    # off: nothing read, nothing written
    sc = scenario_at(0)
    assert design_min_epsilon(sc).source == "solver" and design_min_epsilon(sc).source == "solver"
    assert not (tmp_path / "home").exists()
    chosen = tmp_path / "chosen" / "dir"
    monkeypatch.setenv(design_cache.ENV_VAR, str(chosen))
    assert design_min_epsilon(sc).source == "solver"
    assert only_entry(chosen, "min_epsilon").exists()
    assert design_min_epsilon(sc).source == "cache"


def test_cli_design_cache_option(tmp_path: Path) -> None:
    chosen = tmp_path / "cli-cache"
    cmd = [sys.executable, "-m", "fso_ros.cli", "--design-cache", str(chosen), "design", "--json"]
    env = {**os.environ, design_cache.ENV_VAR: str(tmp_path / "not-this-one")}
    first = json.loads(subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout)
    second = json.loads(subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout)
    assert first["source"] == "solver" and first["delay_aware"]["source"] == "solver"
    assert second["source"] == "cache" and second["delay_aware"]["source"] == "cache"
    assert_allclose(second["K"], first["K"], rtol=1e-9)
    assert_allclose(second["epsilon"], first["epsilon"], rtol=1e-9)
    assert len(list(chosen.glob("*.json"))) == 2 and not (tmp_path / "not-this-one").exists()
    off = subprocess.run(cmd[:4] + ["off"] + cmd[5:], env=env, check=True, capture_output=True, text=True)
    assert json.loads(off.stdout)["source"] == "solver"


CACHED_START = """
import json, sys
from fso_ros.config import load_scenario
from fso_ros.design import resolve_law
import fso_ros.nodes.hinf_controller  # the controller node's own imports (rclpy included)
law = resolve_law(load_scenario(sys.argv[1]))
heavy = sorted({m.split(".")[0] for m in sys.modules} & {"cvxpy", "scipy", "clarabel", "scs", "cvxopt"})
print(json.dumps({"source": law.source, "K": list(law.spec.K), "epsilon": law.epsilon,
                  "norm": law.certificate.verification.scaled_hinf_norm, "heavy": heavy}))
"""


@pytest.mark.parametrize("gain_source", ["delay_aware", "min_epsilon"])
def test_cached_start_imports_neither_cvxpy_nor_scipy(gain_source: str, tmp_path: Path,
                                                       _private_design_cache: Path) -> None:
    params = tmp_path / "params.yaml"
    params.write_text(PARAMS.read_text().replace("gain_source: delay_aware", f"gain_source: {gain_source}")
                      .replace("latency_steps: 0 ", "latency_steps: 2 "))
    sc = load_scenario(params)
    assert sc.gain_source == gain_source and sc.feedback.latency_steps == 2
    fresh = resolve_law(sc)
    assert fresh.source == "solver"
    out = subprocess.run([sys.executable, "-c", CACHED_START, str(params)], check=True, capture_output=True,
                         text=True, env={**os.environ, design_cache.ENV_VAR: str(_private_design_cache)})
    got = json.loads(out.stdout)
    assert got["heavy"] == [], f"a cached start imported {got['heavy']}"
    assert got["source"] == "cache"
    assert_allclose(got["K"], fresh.spec.K, rtol=1e-9)
    assert_allclose(got["epsilon"], fresh.epsilon, rtol=1e-9)
    assert got["norm"] <= 1 + 1e-6


def _writer(directory: str, repeats: int) -> None:
    sc = scenario_at(0)
    plant = augmented_plant(sc)
    made = min_epsilon_gain(plant, 0, sc.solver)  # from the (shared) cache
    key = design_cache.design_key("min_epsilon", plant, 0, sc.solver)
    for _ in range(repeats):
        design_cache.store(key, made.certificate, made.delay_margin_steps, made.predicted_var,
                           directory=Path(directory))


def test_concurrent_writers_leave_a_valid_entry(_private_design_cache: Path,
                                                caplog: pytest.LogCaptureFixture) -> None:
    sc = scenario_at(0)
    plant = augmented_plant(sc)
    fresh = min_epsilon_gain(plant, 0, sc.solver)
    key = design_cache.design_key("min_epsilon", plant, 0, sc.solver)
    context = multiprocessing.get_context("spawn")
    writers = [context.Process(target=_writer, args=(str(_private_design_cache), 200)) for _ in range(2)]
    for w in writers:
        w.start()
    loads = 0
    with caplog.at_level(logging.WARNING, logger="fso_ros.design_cache"):
        while any(w.is_alive() for w in writers):  # read while both write: never a partial entry
            got = design_cache.load(key, plant, delay_augmented(plant, 0))
            assert got is not None
            loads += 1
    for w in writers:
        w.join(30)
        assert w.exitcode == 0
    assert "rejected" not in caplog.text
    assert loads > 0
    final = design_cache.load(key, plant, plant)
    assert final is not None
    assert_allclose(final.certificate.K, fresh.K, rtol=0, atol=0)
    assert [p.name for p in _private_design_cache.iterdir() if p.name.startswith(".tmp-")] == []


def test_unwritable_cache_directory_is_a_warning(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                 caplog: pytest.LogCaptureFixture) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    monkeypatch.setenv(design_cache.ENV_VAR, str(blocker / "designs"))
    with caplog.at_level(logging.WARNING, logger="fso_ros.design_cache"):
        made = design_min_epsilon(scenario_at(0))
    assert made.source == "solver" and made.certificate.verification.lmi_max_eigenvalue < 0
    assert "cannot write" in caplog.text

r"""On-disk cache of certified designs, re-verified with numpy only when loaded.

A design (Theorem 1's ``min_epsilon`` gain, or the ``delay_aware`` predictor/LQ gain with its
Theorem 1 certificate) costs ``import cvxpy`` (about a second) plus the solves; a controller start,
a sweep point or ``fso design`` whose plant was designed before loads the entry instead and
re-verifies it with :func:`fso_ros.certificate.verify` and
:func:`fso_ros.certificate.check_certificate` -- the same independent checks a fresh design passes
(eq. (20) assembled from the cached :math:`K, P = Y^{-1}, \varepsilon, \delta` negative
definite, :math:`A_z - B_z K` Schur, the scaled H-infinity norm at most 1), numpy only -- so a
cached start imports neither cvxpy nor scipy.

**The cache proves the certificate, not optimality.** A loaded ``min_epsilon`` gain is certified
for its epsilon, but that this epsilon is the minimum is the solver's claim when the entry was
written; the ``delay_aware`` figures chosen by the LQ search (``rho``, ``predicted_var``,
``extra_latency_var``) are carried (covered by the entry's digest), while the gain's delay margin
and its predictor structure :math:`K = K_x[A^L, \dots, B]` are recomputed. Results say so:
``"source": "cache"`` (``"solver"`` when designed now).

Key (every input that changes the result): the exact bits of the plant's A, B, E, R, C, H, the
latency, the design kind and its parameters (``synthesis.delay_margin_target``,
``synthesis.extra_latency_variance_factor`` and the LQ search constants), the solver, the versions
of cvxpy, clarabel, scs, cvxopt, numpy, scipy and Python, the package version, a digest of the
design code, and the LMI margin / norm tolerance. An entry whose stored key differs, whose digest
does not match, that cannot be parsed or whose certificate fails the re-verification is rejected
(one warning on stderr) and the design is made afresh and written over it.

Directory: ``$FSO_ROS_DESIGN_CACHE`` if set (``off`` disables the cache), else
``$XDG_CACHE_HOME/fso_ros/designs`` (default ``~/.cache/fso_ros/designs``); ``fso --design-cache
DIR|off <command>`` sets it for any command and the nodes it launches. Entries are
written atomically (a temporary file in the same directory, then :func:`os.replace`), so
concurrent writers (Dask workers, parallel controller starts) leave one complete entry.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fso_ros import __version__
from fso_ros.delay_design import MAX_EXTRA_LATENCY, RHO_RANGE, STABILITY_MARGIN, DelayAwareGain, \
    delay_margin_steps, predictor_gain, spectral_radius, closed_loop
from fso_ros.errors import SynthesisError
from fso_ros.models.plant import AugmentedPlant
from fso_ros.certificate import LMI_MARGIN, NORM_TOLERANCE, HinfResult, check_certificate, in_frame, verify

FloatArray = NDArray[np.float64]

#: Environment variable naming the cache directory (``off``, ``none``, ``0``, ``false``: no cache).
ENV_VAR = "FSO_ROS_DESIGN_CACHE"
DISABLED = ("off", "none", "0", "false", "no")
#: Layout version of an entry; bump when the fields change.
SCHEMA = 1
#: Packages whose versions are part of the key.
VERSIONED = ("cvxpy", "clarabel", "scs", "cvxopt", "numpy", "scipy")
#: Modules whose source is part of the key (a code change invalidates every entry).
CODE = ("synthesis.py", "certificate.py", "delay_design.py", "design.py", "design_cache.py", "numerics.py",
        "models/plant.py")



def _warn(message: str, *args: Any) -> None:
    import logging  # lazily: not on the cached start's path

    logging.getLogger(__name__).warning(message, *args)


def cache_dir() -> Path | None:
    """The cache directory in effect (None: the cache is off)."""
    value = os.environ.get(ENV_VAR)
    if value is not None:
        if value.strip().lower() in DISABLED or not value.strip():
            return None
        return Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "fso_ros" / "designs"


def set_cache_dir(value: str | None) -> None:
    """Use ``value`` (a directory, or ``off``) from now on, in this process and the ones it starts."""
    if value is not None:
        os.environ[ENV_VAR] = value


def installed_versions(names: tuple[str, ...] = VERSIONED) -> dict[str, str | None]:
    """Versions of installed distributions from their ``*.dist-info`` / ``*.egg-info`` names on
    ``sys.path`` (first match wins, as for imports; None: not installed). What
    ``importlib.metadata.version`` answers, without its import (about 30 ms) or the imports of the
    packages themselves (cvxpy: a second)."""
    wanted = {name.lower().replace("-", "_").replace(".", "_"): name for name in names}
    found: dict[str, str | None] = {name: None for name in names}
    for entry in sys.path:
        try:
            listing = os.listdir(entry or ".")
        except OSError:
            continue
        for filename in listing:
            if not filename.endswith((".dist-info", ".egg-info")):
                continue
            parts = filename.rsplit(".", 1)[0].split("-")
            if len(parts) < 2:
                continue
            name = wanted.get(parts[0].lower().replace(".", "_"))
            if name is not None and found[name] is None:
                found[name] = parts[1]
    return found


@lru_cache(maxsize=1)
def _environment() -> dict[str, Any]:
    versions = installed_versions()
    root = Path(__file__).resolve().parent
    code = hashlib.sha256()
    for name in CODE:
        try:
            source = (root / name).read_bytes()
        except OSError:  # e.g. an installation without sources: the package version must do
            source = b"unavailable"
        code.update(name.encode() + b"\0" + source + b"\0")
    return {"versions": versions, "python": platform.python_version(), "fso_ros": __version__,
            "code_sha256": code.hexdigest()}


def _bits(M: Any) -> dict[str, Any]:
    """An array exactly: its shape and the hex form of every float64."""
    a = np.asarray(M, dtype=np.float64)
    return {"shape": list(a.shape), "hex": [float(v).hex() for v in a.ravel()]}


def _array(record: Any, shape: tuple[int, ...] | None = None) -> FloatArray:
    if not isinstance(record, dict) or not isinstance(record.get("hex"), list):
        raise ValueError("an array record needs 'shape' and 'hex'")
    a = np.array([float.fromhex(v) for v in record["hex"]], dtype=np.float64).reshape(record["shape"])
    if shape is not None and a.shape != shape:
        raise ValueError(f"array of shape {a.shape}, expected {shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("array with non-finite entries")
    return a


def _scalar(value: Any) -> float:
    if not isinstance(value, str):
        raise ValueError("a scalar record is a hex float string")
    return float.fromhex(value)


def design_key(kind: str, plant: AugmentedPlant, latency_steps: int, solver: str,
               params: dict[str, Any] | None = None) -> dict[str, Any]:
    """Everything that changes the design of ``kind`` for ``plant`` at latency ``latency_steps``."""
    return {
        "schema": SCHEMA, "kind": kind, "latency_steps": int(latency_steps), "solver": solver,
        "params": dict(params or {}),
        "plant": {name: _bits(getattr(plant, name)) for name in ("A", "B", "E", "R", "C", "H")},
        "lmi_margin": float(LMI_MARGIN).hex(), "norm_tolerance": float(NORM_TOLERANCE).hex(),
        **_environment(),
    }


def delay_aware_params(margin_target: int, variance_factor: float) -> dict[str, Any]:
    """The ``delay_aware`` design's parameters and search constants (part of its key)."""
    return {"delay_margin_target": int(margin_target), "extra_latency_variance_factor": float(variance_factor).hex(),
            "stability_margin": float(STABILITY_MARGIN).hex(), "max_extra_latency": MAX_EXTRA_LATENCY,
            "rho_range": [float(v).hex() for v in RHO_RANGE], "grid_points": 25, "bisections": 24}


def _canonical(value: Any) -> bytes:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def key_digest(key: dict[str, Any]) -> str:
    """SHA-256 of the canonical key (the entry's file name)."""
    return hashlib.sha256(_canonical(key)).hexdigest()


def entry_path(directory: Path, key: dict[str, Any]) -> Path:
    """Where the entry of ``key`` lives in ``directory``."""
    return directory / f"{key['kind']}-L{key['latency_steps']}-{key_digest(key)[:40]}.json"


@dataclass(frozen=True)
class CachedDesign:
    """A re-verified entry: the certificate (verification recomputed now) and the carried figures."""

    certificate: HinfResult
    delay_margin_steps: int
    predicted_var: float
    gain: DelayAwareGain | None
    path: Path


def _certificate_record(cert: HinfResult) -> dict[str, Any]:
    record: dict[str, Any] = {"epsilon": float(cert.epsilon).hex(), "delta": float(cert.delta).hex(),
                              "K": _bits(cert.K), "Y": _bits(cert.Y), "status": cert.status, "solver": cert.solver}
    if cert.frame is not None and cert.frame_Y is not None:
        record["frame"] = _bits(cert.frame)
        record["frame_Y"] = _bits(cert.frame_Y)
    return record


def store(key: dict[str, Any], certificate: HinfResult, margin: int, predicted_var: float,
          gain: DelayAwareGain | None = None, directory: Path | None = None) -> Path | None:
    """Write the entry of ``key`` atomically; None when the cache is off or not writable (a warning)."""
    directory = cache_dir() if directory is None else directory
    if directory is None:
        return None
    result: dict[str, Any] = {"certificate": _certificate_record(certificate), "delay_margin_steps": int(margin),
                              "predicted_var": float(predicted_var).hex()}
    if gain is not None:
        result["gain"] = {"K": _bits(gain.K), "K_x": _bits(gain.K_x), "rho": float(gain.rho).hex(),
                          "delay_margin_steps": int(gain.delay_margin_steps),
                          "predicted_var": float(gain.predicted_var).hex(),
                          "reference_var": float(gain.reference_var).hex(),
                          "extra_latency_var": float(gain.extra_latency_var).hex()}
    body = {"key": key, "result": result}
    entry = {"schema": SCHEMA, "note": "Theorem 1 certificate re-verified on load; optimality is not re-proved",
             **body, "digest": hashlib.sha256(_canonical(body)).hexdigest()}
    import tempfile

    path = entry_path(directory, key)
    tmp: str | None = None
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".json", dir=directory)
        with os.fdopen(fd, "w") as handle:
            handle.write(json.dumps(entry, indent=1, allow_nan=False))
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
        tmp = None
    except OSError as exc:
        _warn("design cache: cannot write %s (%s); the design is not cached", path, exc)
        return None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
    return path


class Rejected(Exception):
    """Why an entry was not used (its text is logged)."""


def _parse(entry: Any, key: dict[str, Any], plant: AugmentedPlant, plant_z: AugmentedPlant,
           path: Path) -> CachedDesign:
    if not isinstance(entry, dict) or entry.get("schema") != SCHEMA:
        raise Rejected("not an entry of this schema")
    body = {"key": entry.get("key"), "result": entry.get("result")}
    if entry["key"] != key:
        raise Rejected("its stored key differs from this design's (plant, latency, parameters or versions)")
    if entry.get("digest") != hashlib.sha256(_canonical(body)).hexdigest():
        raise Rejected("its digest does not match its content")
    result = entry["result"]
    n, m = plant_z.A.shape[0], plant_z.B.shape[1]
    record = result["certificate"]
    K = _array(record["K"], (1, n * m))
    Y = _array(record["Y"], (n, n))
    epsilon, delta = _scalar(record["epsilon"]), _scalar(record["delta"])
    if not (epsilon > 0.0 and math.isfinite(epsilon) and delta > 0.0 and math.isfinite(delta)):
        raise Rejected(f"epsilon = {epsilon!r}, delta = {delta!r} are not positive finite numbers")
    frame = frame_Y = None
    if "frame" in record:
        frame, frame_Y = _array(record["frame"], (n, n)), _array(record["frame_Y"], (n, n))
    start = time.perf_counter()
    if frame is None or frame_Y is None:
        checked_plant, K_check, Y_check = plant_z, K, Y
    else:
        checked_plant, K_check = in_frame(plant_z, frame, K)
        Y_check = frame_Y
    if np.any(np.linalg.eigvalsh((Y_check + Y_check.T) / 2) <= 0.0):
        raise Rejected("its Y is not positive definite")
    verification = verify(checked_plant, K_check, epsilon, delta, Y_check)
    try:
        check_certificate(checked_plant, verification, epsilon, delta)
    except SynthesisError as exc:
        raise Rejected(f"its certificate fails the re-verification: {exc}") from None
    if frame is not None and frame_Y is not None:
        T = np.linalg.inv(frame)
        Y_plant = T @ frame_Y @ T.T  # as certify_gain maps the certificate back
        if not np.allclose(Y, (Y_plant + Y_plant.T) / 2, rtol=1e-12, atol=1e-12 * float(np.abs(Y).max())):
            raise Rejected("its Y is not the certificate's Y (frame_Y) in the plant's coordinates")
    L = key["latency_steps"]
    margin = delay_margin_steps(plant, K, L)
    if margin != result["delay_margin_steps"]:
        raise Rejected(f"its delay margin {result['delay_margin_steps']} differs from the recomputed {margin}")
    gain: DelayAwareGain | None = None
    if "gain" in result:
        g = result["gain"]
        K_x = _array(g["K_x"], (1, plant.A.shape[0]))
        K_g = _array(g["K"], (1, n))
        if not (np.array_equal(K_g, K) and np.allclose(predictor_gain(plant, K_x, L), K, rtol=1e-12, atol=0.0)):
            raise Rejected("its gain is not the predictor K_x [A^L, ..., B] of its K_x")
        if g["delay_margin_steps"] != margin:
            raise Rejected("its gain's delay margin differs from the recomputed one")
        gain = DelayAwareGain(K=K_g, K_x=K_x, rho=_scalar(g["rho"]), latency_steps=L, delay_margin_steps=margin,
                              predicted_var=_scalar(g["predicted_var"]), reference_var=_scalar(g["reference_var"]),
                              extra_latency_var=_scalar(g["extra_latency_var"]),
                              closed_loop_spectral_radius=spectral_radius(closed_loop(plant_z, K)))
    cert = HinfResult(epsilon=epsilon, K=K, delta=delta, Y=Y, status=str(record["status"]),
                      solver=str(record["solver"]),
                      verification=verification, time_s=time.perf_counter() - start, frame=frame, frame_Y=frame_Y)
    return CachedDesign(certificate=cert, delay_margin_steps=margin, predicted_var=_scalar(result["predicted_var"]),
                        gain=gain, path=path)


def load(key: dict[str, Any], plant: AugmentedPlant, plant_z: AugmentedPlant,
         directory: Path | None = None) -> CachedDesign | None:
    """The re-verified entry of ``key``, or None (absent, cache off, or rejected: a warning says why)."""
    directory = cache_dir() if directory is None else directory
    if directory is None:
        return None
    path = entry_path(directory, key)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as exc:
        _warn("design cache: cannot read %s (%s); designing afresh", path, exc)
        return None
    try:
        return _parse(json.loads(data.decode("utf-8")), key, plant, plant_z, path)
    except Rejected as exc:
        reason = str(exc)
    except (ValueError, KeyError, TypeError, AttributeError, np.linalg.LinAlgError) as exc:
        reason = f"it is malformed ({type(exc).__name__}: {exc})"
    _warn("design cache: rejected %s: %s; designing afresh", path, reason)
    return None

"""The design artefact: ``design.json`` (contract: docs/design-json.md), its hash, ``design.mat``,
and the all-or-nothing write of an output folder.

``design.json`` is the one file codegen, the SIL harness and the host read.  Its ``hash`` is
the SHA-256 of the canonical JSON (sort_keys, separators ``(",", ":")``) of the document
without the ``hash`` key, so anyone can recompute it; the firmware reports it on request.
Floats are written with Python's shortest round-trip repr, so reading and re-dumping the
document reproduces the hash exactly.  Non-finite numbers (which JSON cannot hold) are
written as ``null``; a design that passed verification has none in its matrices.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import scipy.io

from designer.config import Config
from designer.estimator import AlphaBeta
from designer.model import Model
from designer.sampled import discretise

__all__ = [
    "SCHEMA_VERSION",
    "PeriodRecord",
    "build_design_document",
    "canonical_hash",
    "design_json_text",
    "jsonable",
    "write_mat",
    "write_output_dir",
]

SCHEMA_VERSION = 1


def jsonable(value: Any) -> Any:
    """Plain JSON data from numpy arrays, tuples, dataclasses of numbers and friends.

    Values that are not data (objects without a JSON form) are dropped from mappings, so
    method-specific ``details`` can carry rich objects without breaking the artefact.
    """
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            j = jsonable(v)
            if j is not _DROP:
                out[str(k)] = j
        return out
    if isinstance(value, list | tuple):
        items = [jsonable(v) for v in value]
        return [v for v in items if v is not _DROP]
    return _DROP


_DROP = object()


def canonical_hash(doc: Mapping[str, Any]) -> str:
    """SHA-256 hex of the canonical JSON of ``doc`` without its ``hash`` key."""
    body = {k: v for k, v in doc.items() if k != "hash"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


@dataclasses.dataclass(frozen=True)
class PeriodRecord:
    """One period's design as written: selection, gain, Lyapunov matrix, certified values."""

    gamma: list[int]
    K: np.ndarray
    P: np.ndarray
    alpha: float
    mu: float
    mu0: float
    mu1: float
    bounds: dict[str, float]
    lmi_max_eig: dict[str, float]

    def to_json(self) -> dict[str, Any]:
        return jsonable(
            {
                "gamma": self.gamma,
                "K": self.K,
                "P": self.P,
                "alpha": self.alpha,
                "mu": self.mu,
                "mu0": self.mu0,
                "mu1": self.mu1,
                "bounds": self.bounds,
                "lmi_max_eig": self.lmi_max_eig,
            }
        )


def build_design_document(
    *,
    cfg: Config,
    config_text: str,
    model: Model,
    method: str,
    periods: list[PeriodRecord],
    order: list[int],
    dwell_s: list[float],
    estimator: AlphaBeta,
    verification: dict[str, Any],
    solver_records: list[dict[str, Any]],
    curve: list[tuple[float, float]],
    details: Mapping[str, Any],
    overrides: Mapping[str, Any],
    created: str | None = None,
) -> dict[str, Any]:
    """The whole design.json document, hash included (see docs/design-json.md).

    ``order`` and ``dwell_s`` are the cyclic schedule (one period: ``[0]`` and its length).
    """
    Ts = estimator.Ts
    Ad, Bud = discretise(model.A, model.Bu, Ts)
    _, Bdd = discretise(model.A, model.Bd_all, Ts)
    act = cfg.actuator
    doc: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "created": created or datetime.now(UTC).isoformat(timespec="seconds"),
        "method": method,
        "config": cfg.model_dump(mode="json"),
        "config_text": config_text,
        "overrides": dict(overrides),
        "model": {
            "A": model.A,
            "Bu": model.Bu,
            "Bd": model.Bd_all,
            "C": model.C,
            "D": model.D,
            "n_x": model.n_x,
            "n_u": model.n_u,
            "n_mass": model.n_mass,
            "state_scaling": model.state_scaling(),
            "disturbance_model": model.disturbance_model,
        },
        "periods": [p.to_json() for p in periods],
        "schedule": {
            "period_length_s": cfg.periods.length_s,
            "order": list(order),
            "dwell_s": list(dwell_s),
        },
        "estimator": {
            "kind": "alpha_beta",
            "rate_hz": estimator.rate_hz,
            "alpha": estimator.alpha,
            "beta": estimator.beta,
            "bandwidth_hz": estimator.bandwidth_hz,
            "pole": estimator.pole,
        },
        "discrete": {"Ts": Ts, "Ad": Ad, "Bud": Bud, "Bdd": Bdd},
        "actuator": {
            "force_per_volt_N_per_V": act.force_per_volt_N_per_V,
            "force_offset_N": act.force_offset_N,
            "supply_voltage_V": act.supply_voltage_V,
            "max_force_N": act.max_force_N,
            "compensate_offset": act.compensate_offset,
        },
        "firmware": cfg.firmware.model_dump(mode="json"),
        "verification": verification,
        "solver": solver_records,
        "curve": [list(c) for c in curve],
        "method_details": details,
    }
    doc = jsonable(doc)
    doc["hash"] = canonical_hash(doc)
    return doc


def design_json_text(doc: Mapping[str, Any]) -> str:
    """design.json as written: sorted keys, indent 2, strict JSON (no NaN/Infinity)."""
    return json.dumps(doc, sort_keys=True, indent=2, allow_nan=False) + "\n"


def write_mat(path: Path, doc: Mapping[str, Any]) -> None:
    """design.mat for MATLAB labs: the model, the discrete model and every period's gains.

    Variables: A, Bu, Bd, C, D, Ad, Bud, Bdd, Ts, K<j>, P<j>, gamma<j>, alpha<j>, mu<j> for
    each period j (0-based), est_alpha, est_beta, max_force_N, design_hash.
    """
    m, dsc = doc["model"], doc["discrete"]
    data: dict[str, Any] = {
        "A": np.asarray(m["A"]),
        "Bu": np.asarray(m["Bu"]),
        "Bd": np.asarray(m["Bd"]),
        "C": np.asarray(m["C"]),
        "D": np.asarray(m["D"]),
        "Ad": np.asarray(dsc["Ad"]),
        "Bud": np.asarray(dsc["Bud"]),
        "Bdd": np.asarray(dsc["Bdd"]),
        "Ts": float(dsc["Ts"]),
        "est_alpha": float(doc["estimator"]["alpha"]),
        "est_beta": float(doc["estimator"]["beta"]),
        "max_force_N": float(doc["actuator"]["max_force_N"]),
        "design_hash": str(doc["hash"]),
    }
    for j, p in enumerate(doc["periods"]):
        data[f"K{j}"] = np.asarray(p["K"])
        data[f"P{j}"] = np.asarray(p["P"])
        data[f"gamma{j}"] = np.asarray(p["gamma"], dtype=float)
        data[f"alpha{j}"] = float(p["alpha"])
        data[f"mu{j}"] = float(p["mu"])
    scipy.io.savemat(str(path), data, do_compression=True)


def write_output_dir(out_dir: Path, writers: Mapping[str, Callable[[Path], None]]) -> Path:
    """Write every file into a temporary folder beside ``out_dir``, then rename it into place.

    Each writer gets the full path of its file.  If any writer fails, the temporary folder
    is removed and ``out_dir`` is left as it was, so no partial output is ever visible.  An
    existing ``out_dir`` is replaced as a whole.
    """
    out_dir = Path(out_dir)
    parent = out_dir.parent if str(out_dir.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".tmp", dir=parent))
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it private; the result is not
        for name, write in writers.items():
            write(tmp / name)
        old = None
        if out_dir.exists():
            old = parent / f".{out_dir.name}.{os.getpid()}.old"
            os.replace(out_dir, old)
        os.replace(tmp, out_dir)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        with contextlib.suppress(OSError):
            shutil.rmtree(tmp)
        raise
    return out_dir

"""A fixture design for the firmware's tests (and the SIL harness until ``exo design`` lands).

The gain is a plain continuous LQR on the config's model, *not* a robust design: it only gives
the firmware a realistic, stabilising K of the right shape.  Everything else follows the
design.json contract (docs/design-json.md), hash included.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg as sla

from designer.config import Config, load_config
from designer.estimator import alpha_beta_gains
from designer.model import build_model
from firmware.design_io import canonical_hash

__all__ = ["fixture_design", "rehash", "variant_config", "write_fixture"]


def fixture_design(
    cfg: Config | None = None,
    config_text: str = "",
    gammas: list[list[int]] | None = None,
    q_pos: float = 100.0,
    q_vel: float = 0.01,
    r: float = 1.0,
) -> dict[str, Any]:
    """A design.json document (as a dict, hashed) with one LQR gain per selection."""
    if cfg is None:
        cfg, config_text = load_config(None)
    m = build_model(cfg)
    n_x, n_u, n_mass = m.n_x, m.n_u, m.n_mass
    rate = cfg.firmware.control_rate_hz
    Ts = 1.0 / rate
    gammas = gammas or [[1] * n_u]
    Q = np.diag([q_pos] * n_mass + [q_vel] * n_mass)
    periods = []
    for g in gammas:
        sel = np.asarray(g, dtype=bool)
        B = m.Bu[:, sel]
        P = sla.solve_continuous_are(m.A, B, Q, r * np.eye(int(sel.sum())))
        K = np.zeros((n_u, n_x))
        K[sel, :] = np.linalg.solve(r * np.eye(int(sel.sum())), B.T @ P)
        periods.append({
            "gamma": [int(x) for x in g], "K": K.tolist(), "P": P.tolist(), "alpha": 0.0,
            "mu": 0.0, "mu0": 0.0, "mu1": 0.0, "bounds": {"lower": 0.0, "upper": 0.0, "gap": 0.0},
            "lmi_max_eig": {"decay": 0.0, "output": 0.0, "input": 0.0, "p_min": 0.0},
        })
    M = np.zeros((n_x + n_u, n_x + n_u))
    M[:n_x, :n_x] = m.A * Ts
    M[:n_x, n_x:] = m.Bu * Ts
    E = sla.expm(M)
    est = alpha_beta_gains(cfg.firmware.estimator_bandwidth_hz, rate)
    a, b = est.alpha, est.beta
    act = cfg.actuator
    n_p = len(periods)
    doc: dict[str, Any] = {
        "schema_version": 1,
        "config": cfg.model_dump(mode="json"),
        "config_text": config_text,
        "model": {"A": m.A.tolist(), "Bu": m.Bu.tolist(), "Bd": m.Bd_all.tolist(),
                  "C": m.C.tolist(), "D": m.D.tolist(), "n_x": n_x, "n_u": n_u,
                  "n_mass": n_mass, "state_scaling": m.state_scaling().tolist()},
        "periods": periods,
        "schedule": {"period_length_s": cfg.periods.length_s, "order": list(range(n_p)),
                     "dwell_s": [cfg.periods.length_s] * n_p},
        "estimator": {"kind": "alpha_beta", "rate_hz": float(rate), "alpha": a, "beta": b},
        "discrete": {"Ts": Ts, "Ad": E[:n_x, :n_x].tolist(), "Bud": E[:n_x, n_x:].tolist(),
                     "Bdd": E[:n_x, n_x:].tolist()},
        "actuator": {"force_per_volt_N_per_V": act.force_per_volt_N_per_V,
                     "force_offset_N": act.force_offset_N,
                     "supply_voltage_V": act.supply_voltage_V, "max_force_N": act.max_force_N,
                     "compensate_offset": act.compensate_offset},
        "firmware": cfg.firmware.model_dump(mode="json"),
        "verification": {"hurwitz": True, "passed": True},
        "solver": [{"stage": "fixture", "solver": "scipy-care", "status": "optimal",
                    "iterations": 0, "tolerance": 0.0, "wall_s": 0.0}],
        "method": "A",
        "created": "2026-01-01T00:00:00Z",
    }
    doc["hash"] = canonical_hash(doc)
    return doc


def variant_config(**firmware: object) -> tuple[Config, str]:
    """The built-in config with some [firmware] / [periods] keys replaced (for tests).

    Keys ``periods_length_s`` and ``number_format`` etc. map to their sections; the TOML text
    is rebuilt so that design.json's ``config_text`` stays truthful.
    """
    import tomllib

    import tomli_w

    from designer.config import default_config_text, parse_config

    raw = tomllib.loads(default_config_text())
    for k, v in firmware.items():
        if k.startswith("periods_"):
            raw["periods"][k.removeprefix("periods_")] = v
        else:
            raw["firmware"][k] = v
    text = tomli_w.dumps(raw)
    return parse_config(text, "test variant"), text


def rehash(doc: dict[str, Any]) -> dict[str, Any]:
    """Recompute the content hash after a test edited the document."""
    doc["hash"] = canonical_hash(doc)
    return doc


def write_fixture(path: str | Path, doc: dict[str, Any] | None = None) -> Path:
    """Write a fixture design.json (sort_keys, indent 2, as ``exo design`` does)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(doc if doc is not None else fixture_design(), sort_keys=True, indent=2))
    return p

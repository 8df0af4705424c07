"""Redesign around damaged ESAs says how much performance the damage cost."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from designer.config import load_config
from designer.lmi import synthesize
from designer.model import build_model


def test_damaged_redesign_reports_the_loss(tmp_path):
    out = tmp_path / "d"
    proc = subprocess.run(
        [sys.executable, "-m", "designer.cli", "design", "--method", "A", "--alpha", "0.1",
         "--damaged", "2,7", "--out", str(out), "--json"],
        capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    dmg = summary["damage"]
    assert dmg["damaged"] == [2, 7]
    cfg, _ = load_config()
    model = build_model(cfg)
    intact = synthesize(model, np.ones(8, dtype=bool), 0.1, rho=cfg.performance.rho,
                        u_max=cfg.performance.u_max_N)
    assert dmg["mu_undamaged"] == pytest.approx(intact.mu, rel=1e-6)
    assert dmg["gamma_undamaged"] == [1] * 8
    assert dmg["loss_percent"] == pytest.approx(
        100 * (dmg["mu"] - dmg["mu_undamaged"]) / dmg["mu_undamaged"])
    assert "damaged: mu" in proc.stderr
    design = json.loads((out / "design.json").read_text())
    assert design["periods"][0]["gamma"][1] == 0 and design["periods"][0]["gamma"][6] == 0

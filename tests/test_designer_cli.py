"""``exo design``, ``exo pareto`` and ``exo config`` end to end, and the artefact they write.

The default is designed in a subprocess exactly as a user runs it (method A at a fixed
alpha, and the default method C), then the written design.json is read back by its two
consumers (firmware codegen and the SIL harness), its hash recomputed, the .mat loaded.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from designer.config import default_config_text, load_config
from designer.export import canonical_hash, write_output_dir

EXO = [sys.executable, "-m", "designer.cli"]
ROOT = Path(__file__).resolve().parents[1]

# a 3-ESA chain: 12 states, small SDPs, so method C and the Pareto front run in seconds
SMALL = """
name = "small-chain"
[network]
esas_per_fibre = 3
[design]
alpha = 0.1
target_mu2 = 0.4
[firmware]
pwm_pins = [5, 2, 3]
dir_pins = [22, 23, 24]
adc_channels = [0, 1, 2, 3, 4, 5]
"""


def _exo(args: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*EXO, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, check=False
    )


def _check_artefact(out: Path, n_u: int, n_x: int, *, bounds_ordered: bool = True) -> dict:
    for name in ("design.json", "report.md", "design.mat", "fig_norms.png", "fig_u.png",
                 "fig_x1.png", "fig_estimator.png"):
        assert (out / name).is_file(), name
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]
    doc = json.loads((out / "design.json").read_text())
    # the hash names the content, by the documented rule and by the firmware's reader
    assert doc["hash"] == canonical_hash(doc)
    from firmware.design_io import canonical_hash as fw_hash
    from firmware.design_io import parse_design as fw_parse
    from hil.design_file import parse_design as sil_parse

    assert fw_hash(doc) == doc["hash"]
    fw = fw_parse(doc, "design.json")
    sil = sil_parse(doc, "design.json")
    assert fw.n_x == n_x and sil.n_mass == n_x // 2
    assert doc["schema_version"] == 1
    for key in ("config", "config_text", "model", "periods", "schedule", "estimator",
                "discrete", "actuator", "firmware", "verification", "solver", "method",
                "created"):
        assert key in doc, key
    p0 = doc["periods"][0]
    K = np.asarray(p0["K"])
    assert K.shape == (n_u, n_x)
    g = np.asarray(p0["gamma"], dtype=bool)
    assert np.all(K[~g] == 0)  # inactive ESAs have zero rows
    assert p0["mu"] == pytest.approx(np.sqrt(p0["mu0"] * p0["mu1"]))
    if bounds_ordered:
        assert p0["bounds"]["lower"] <= p0["bounds"]["upper"] * (1 + 1e-9)
    assert all(v <= 1e-6 for k, v in p0["lmi_max_eig"].items() if k != "p_min")
    assert p0["lmi_max_eig"]["p_min"] > 0
    ver = doc["verification"]
    assert ver["passed"] and ver["hurwitz"] and ver["sim"]["ok"] and ver["sampled"]["ok"]
    assert ver["sim"]["max_p_norm"] <= ver["sim"]["bound_p"]
    assert ver["sampled"]["spectral_radius"] < 1
    assert doc["schedule"] == {"order": [0], "dwell_s": [doc["config"]["periods"]["length_s"]],
                               "period_length_s": doc["config"]["periods"]["length_s"]}
    assert doc["estimator"]["rate_hz"] == doc["firmware"]["control_rate_hz"]
    assert np.asarray(doc["discrete"]["Ad"]).shape == (n_x, n_x)
    assert all({"stage", "solver", "status", "iterations", "tolerance", "wall_s"} <= set(r)
               for r in doc["solver"])
    mat = scipy.io.loadmat(out / "design.mat")
    np.testing.assert_allclose(mat["K0"], K)
    np.testing.assert_allclose(mat["A"], np.asarray(doc["model"]["A"]))
    assert str(mat["design_hash"][0]) == doc["hash"]
    report = (out / "report.md").read_text()
    assert doc["hash"] in report and "Differences from the paper" in report
    assert "![fig_norms.png](fig_norms.png)" in report
    # the estimator bandwidth's trade-off for the firmware's gains: the configured
    # bandwidth's point is the verified loop itself
    assert "![fig_estimator.png](fig_estimator.png)" in report
    smp = doc["verification"]["sampled"]
    bw = doc["config"]["firmware"]["estimator_bandwidth_hz"]
    (here,) = [p for p in smp["estimator_sweep"] if p["bandwidth_hz"] == bw]
    assert here["spectral_radius"] == smp["spectral_radius"]
    assert here["max_force_rms_N"] == smp["noise"]["max_force_rms_N"]
    # the board's loop has its own certified bound, the same one the sweep gives there
    assert here["mu_board"] == smp["board"]["mu_board"] >= smp["board"]["mu_ticks"] > 0
    assert "certified mu of the board's loop" in report
    assert "**Hint:** at " in report or "is the best of the bandwidths" in report
    return doc


def test_the_bandwidth_hint_weighs_performance_against_noise() -> None:
    """The report suggests the swept bandwidth with the smallest certified board mu among
    those whose force noise stays within NOISE_HEADROOM of the configured one's."""
    from designer.report import NOISE_HEADROOM, _bandwidth_hint

    def pt(bw: float, mu: float, noise: float) -> dict:
        return {"bandwidth_hz": bw, "mu_board": mu, "max_force_rms_fraction": noise}

    sweep = [pt(30, math.inf, math.inf), pt(40, 0.5, 0.02), pt(60, 0.3, 0.029),
             pt(80, 0.2, 0.02 * NOISE_HEADROOM * 1.01)]
    (hint, _) = _bandwidth_hint(sweep, 40)
    assert hint.startswith("**Hint:** at 60 Hz") and "0.60x" in hint
    (same, _) = _bandwidth_hint([pt(40, 0.2, 0.02), pt(60, 0.3, 0.021)], 40)
    assert "is the best of the bandwidths" in same
    assert _bandwidth_hint([pt(40, math.inf, math.inf)], 40) == []


def test_design_method_a_on_the_default(tmp_path: Path) -> None:
    out = tmp_path / "designA"
    proc = _exo(["design", "--method", "A", "--alpha", "0.1", "--out", str(out), "--json"],
                tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "exo:" in proc.stderr  # progress goes to stderr
    summary = json.loads(proc.stdout)
    doc = _check_artefact(out, 8, 32)
    p0 = doc["periods"][0]
    assert p0["gamma"] == [1] * 8 and p0["alpha"] == 0.1
    assert summary["mu"] == pytest.approx(p0["mu"]) and summary["hash"] == doc["hash"]
    # designer-notes.md: one exact SDP at alpha = 0.1 for full actuation, mu ~ 0.33
    assert 0.2 < p0["mu"] < 0.45
    assert doc["config_text"] == default_config_text()
    assert doc["overrides"] == {"design.method": "A", "design.alpha": 0.1}
    # number_format = "fixed", gain_bits = "auto": 8 ESAs' 16-bit step exceeds its budget, so
    # the sampled loop was verified with the firmware's int8 gains, which are certified
    # themselves, at a mu within 2 % of the design's
    assert doc["verification"]["sampled"]["gains"].startswith("the firmware's int8 ")
    fg = doc["verification"]["firmware_gains"]
    assert fg["gain_bits"] == 8 and fg["certified"]
    assert p0["mu"] <= fg["mu"] < 1.02 * p0["mu"]
    assert summary["firmware_gains"] == fg
    # all 8 ESAs with the default 40 Hz estimator: stable with the board's ~0.9 ms loop
    # delay (firmware/timing.py) too
    smp = doc["verification"]["sampled"]
    assert 0.8e-3 < smp["loop_delay_s"] < 1.1e-3 and smp["spectral_radius"] < 1
    assert smp["spectral_radius_delayed"] < 1


def test_a_design_unstable_with_the_boards_loop_delay_is_not_written(tmp_path: Path) -> None:
    """The 25 Hz estimator of sessions 1-2: all 8 ESAs are stable in the undelayed sampled
    loop but not with the board's delay, as PIL showed (positions grew until a sensor fault
    at 0.21 s): verification fails, saying why and what to change, and nothing is written."""
    cfg = tmp_path / "bw25.toml"
    cfg.write_text(default_config_text().replace("estimator_bandwidth_hz = 40.0",
                                                 "estimator_bandwidth_hz = 25.0"))
    out = tmp_path / "bw25"
    proc = _exo(["design", str(cfg), "--method", "A", "--alpha", "0.1", "--out", str(out)],
                tmp_path)
    assert proc.returncode == 1, proc.stderr
    assert "failed verification" in proc.stderr
    assert re.search(r"with the board's loop delay of 0\.9\d ms", proc.stderr), proc.stderr
    assert "unstable" in proc.stderr
    assert "firmware.estimator_bandwidth_hz" in proc.stderr and "Traceback" not in proc.stderr
    assert not (out / "design.json").exists()


def test_a_network_larger_than_one_board_is_designed_and_recorded(tmp_path: Path) -> None:
    # 9 ESAs in series: 36 states, more than one ATmega2560 build holds (32)
    cfg = tmp_path / "nine.toml"
    cfg.write_text(default_config_text().replace("esas_per_fibre = 8", "esas_per_fibre = 9"))
    out = tmp_path / "nine"
    proc = _exo(["design", str(cfg), "--method", "A", "--alpha", "0.1", "--out", str(out)],
                tmp_path)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "design.json").read_text())
    assert doc["model"]["n_x"] == 36 and doc["verification"]["passed"] is True
    assert "exceed one ATmega2560 build" in doc["verification"]["sampled"]["gains"]
    assert (out / "report.md").exists() and (out / "design.mat").exists()
    # the firmware side refuses it with the limit named
    codegen = _exo(["codegen", str(out / "design.json"), "--out", str(tmp_path / "gen")],
                   tmp_path)
    assert codegen.returncode == 2 and "n_x" in codegen.stderr
    assert "Traceback" not in codegen.stderr


def test_design_default_method_c(tmp_path: Path) -> None:
    """Plain ``exo design`` (method C, the paper's Scenario C) into the default out dir."""
    proc = _exo(["design", "--json"], tmp_path, timeout=900)
    assert proc.returncode == 0, proc.stderr
    cfg, _ = load_config(None)
    out = tmp_path / "out" / cfg.name
    doc = _check_artefact(out, 8, 32)
    p0 = doc["periods"][0]
    assert doc["method"] == "C"
    assert p0["mu"] ** 2 <= cfg.design.target_mu2
    assert p0["bounds"]["gap"] == 0  # proven
    # one ESA: stable with the board's loop delay too, and nothing to warn about
    smp = doc["verification"]["sampled"]
    assert smp["spectral_radius_delayed"] < 1


def test_damaged_esas_stay_off_and_the_old_output_is_replaced(tmp_path: Path) -> None:
    (tmp_path / "small.toml").write_text(SMALL)
    out = tmp_path / "d"
    out.mkdir()
    (out / "stale.txt").write_text("from an earlier run")
    proc = _exo(["design", "small.toml", "--method", "C", "--damaged", "2", "--out", str(out)],
                tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert not (out / "stale.txt").exists()  # the folder is replaced as a whole
    doc = _check_artefact(out, 3, 12)
    assert doc["periods"][0]["gamma"][1] == 0
    assert doc["config"]["periods"]["damaged"] == [2]
    assert doc["overrides"]["periods.damaged"] == [2]


def test_design_method_b(tmp_path: Path) -> None:
    """Method B (SCA + slicing) through the CLI on a small chain.

    Its bounds are not checked for order here: method B reports the SCA's value as
    ``lower``, which is an upper bound on the relaxation, not a bound on the optimum
    (reported to the method's owner).
    """
    (tmp_path / "small.toml").write_text(SMALL)
    out = tmp_path / "b"
    proc = _exo(["design", "small.toml", "--method", "B", "--out", str(out), "--json"],
                tmp_path)
    assert proc.returncode == 0, proc.stderr
    doc = _check_artefact(out, 3, 12, bounds_ordered=False)
    assert doc["method"] == "B"
    assert doc["periods"][0]["mu"] ** 2 <= 0.4


def test_a_design_failing_verification_is_not_written(tmp_path: Path) -> None:
    """An estimator too slow for the gains: the sampled loop is unstable, exit 1."""
    slow = SMALL.replace("[firmware]\n", "[firmware]\nestimator_bandwidth_hz = 0.5\n")
    (tmp_path / "slow.toml").write_text(slow)
    proc = _exo(["design", "slow.toml", "--method", "A", "--out", str(tmp_path / "x")],
                tmp_path)
    assert proc.returncode == 1, proc.stderr
    assert "failed verification" in proc.stderr and "sampled loop" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "x").exists()


def test_pareto_table_and_plot(tmp_path: Path) -> None:
    (tmp_path / "small.toml").write_text(SMALL)
    out = tmp_path / "p"
    proc = _exo(["pareto", "small.toml", "--out", str(out)], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "Pareto front" in proc.stdout
    doc = json.loads((out / "pareto.json").read_text())
    assert [r["k"] for r in doc["rows"]] == [1, 2, 3]
    assert doc["alpha"] == 0.1 and doc["proven"]
    # k = 1: ESA 1 beats ESA 3 (the paper's D breaks the mirror) and ESA 2 cannot stabilise
    assert doc["rows"][0]["esas"] == [1]
    assert doc["rows"][0]["mu"] == pytest.approx(0.1810, rel=2e-3)
    assert (out / "pareto.png").stat().st_size > 0


def test_rotation_of_two_periods(tmp_path: Path) -> None:
    """periods.count > 1: the rotation's schedule is written with every period verified."""
    rot = SMALL.replace(
        "[firmware]\n",
        "[periods]\ncount = 2\nlength_s = 120.0\nmax_active = 2\nmax_consecutive_on = 1\n"
        "[firmware]\n",
    ).replace("target_mu2 = 0.4\n", "actuator_weight = 0.01\n")
    (tmp_path / "rot.toml").write_text(rot)
    out = tmp_path / "r"
    proc = _exo(["design", "rot.toml", "--out", str(out), "--json"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "design.json").read_text())
    assert doc["hash"] == canonical_hash(doc)
    assert len(doc["periods"]) == 2 and doc["schedule"]["order"] == [0, 1]
    assert doc["schedule"]["dwell_s"] == [120.0, 120.0]
    g0, g1 = (np.asarray(p["gamma"]) for p in doc["periods"])
    assert not np.any(g0 & g1)  # max_consecutive_on = 1: no ESA on in both periods
    ver = doc["verification"]
    assert ver["passed"] and len(ver["periods"]) == 2 and ver["switching"]["stable"]
    assert all(v["sampled"]["spectral_radius"] < 1 for v in ver["periods"])
    from firmware.design_io import parse_design

    assert parse_design(doc).n_periods == 2


def test_config_show_and_list(tmp_path: Path) -> None:
    proc = _exo(["config", "--show"], tmp_path)
    assert proc.returncode == 0 and proc.stdout == default_config_text()
    two = _exo(["config", "--show", "paper-2x4"], tmp_path)
    assert two.returncode == 0 and "fibres = 2" in two.stdout
    (tmp_path / "small.toml").write_text(SMALL)
    mine = _exo(["config", "--show", "small.toml"], tmp_path)
    assert mine.stdout == SMALL
    listed = _exo(["config", "--list"], tmp_path)
    assert "paper" in listed.stdout and "paper-2x4" in listed.stdout
    # the config printed is a valid config
    (tmp_path / "shown.toml").write_text(two.stdout)
    cfg, _ = load_config(tmp_path / "shown.toml")
    assert cfg.network.fibres == 2


def test_output_is_all_or_nothing(tmp_path: Path) -> None:
    out = tmp_path / "res"

    def boom(path: Path) -> None:
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_output_dir(out, {"a.txt": lambda p: p.write_text("a"), "b.txt": boom})
    assert list(tmp_path.iterdir()) == []
    write_output_dir(out, {"a.txt": lambda p: p.write_text("a")})
    assert (out / "a.txt").read_text() == "a"
    with pytest.raises(RuntimeError):
        write_output_dir(out, {"b.txt": boom})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]
    assert (out / "a.txt").read_text() == "a"  # the previous result is untouched


def test_readme_starts_with_the_two_commands() -> None:
    lines = (ROOT / "README.md").read_text().splitlines()
    assert lines[:4] == [
        "```bash",
        "bash scripts/setup.sh && .venv/bin/exo design",
        "bash scripts/test.sh",
        "```",
    ]
    assert "scripts/test.sh" in (ROOT / ".ci" / "run").read_text()


def test_json_form_of_design_data() -> None:
    from designer.export import jsonable

    data = {"a": np.arange(3), "b": (np.float64(1.5), np.inf, np.nan), "c": np.bool_(True),
            "d": object(), "e": [np.int64(2), {"f": -np.inf}]}
    assert jsonable(data) == {"a": [0, 1, 2], "b": [1.5, None, None], "c": True,
                              "e": [2, {"f": None}]}
    doc = {"x": 0.1 + 0.2, "y": [1e-300, 3.141592653589793], "hash": "ignored"}
    h = canonical_hash(doc)
    again = json.loads(json.dumps(doc, sort_keys=True, indent=2))
    assert canonical_hash(again) == h  # floats round-trip, so the hash survives a re-read
    assert canonical_hash({**doc, "hash": "other"}) == h
    assert canonical_hash({**doc, "x": 0.3}) != h

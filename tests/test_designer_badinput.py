"""Bad input through the real CLI: message names the field, says what and how; exit 2; no
traceback; no output written.

Each case runs ``exo design`` in a subprocess in an empty folder, exactly as a user would.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EXO = [sys.executable, "-m", "designer.cli"]


def _run(args: list[str], cwd: Path, timeout: float = 240) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*EXO, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, check=False
    )


def _assert_user_error(proc: subprocess.CompletedProcess[str], cwd: Path, *needles: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    for n in needles:
        assert n in proc.stderr, (n, proc.stderr)
    assert not (cwd / "out").exists()
    assert [p.name for p in cwd.iterdir()] == [p.name for p in cwd.iterdir() if p.suffix == ".toml"]


# (config text, what the message must contain)
CASES = {
    "unknown_key": ("[network]\nmasses_kg = 3e-3\n", ["network.masses_kg", "remove it"]),
    "unknown_section": ("[netwrok]\nfibres = 1\n", ["netwrok", "remove it"]),
    "wrong_type": ('[network]\nmass_kg = "heavy"\n', ["network.mass_kg", "'heavy'"]),
    "zero_mass": ("[network]\nmass_kg = 0\n", ["network.mass_kg", "greater than 0"]),
    "negative_stiffness": ("[network]\nk1_N_per_m = -0.3\n", ["network.k1_N_per_m", "positive"]),
    "negative_damping": ("[network]\nc2_Ns_per_m = -1.0\n", ["network.c2_Ns_per_m"]),
    "empty_network": ("[network]\nesas_per_fibre = 0\n", ["network.esas_per_fibre"]),
    "no_fibres": ("[network]\nfibres = 0\n", ["network.fibres"]),
    "zero_u_max": ("[performance]\nu_max_N = 0\n", ["performance.u_max_N", "greater than 0"]),
    "negative_u_max": ("[performance]\nu_max_N = -5\n", ["performance.u_max_N"]),
    "alpha_range": (
        "[design]\nalpha_min = 0.5\nalpha_max = 0.1\n",
        ["design", "alpha_min (0.5) must be smaller than alpha_max (0.1)"],
    ),
    "negative_alpha": ("[design]\nalpha = -0.1\n", ["design.alpha"]),
    "bad_literal": ('[design]\nmethod = "D"\n', ["design.method", "use one of the values"]),
    "bad_toml": ("[network\nfibres = 1\n", ["not valid TOML"]),
    "damaged_in_file": ("[periods]\ndamaged = [9]\n", ["periods.damaged", "ESAs 1..8"]),
    "no_force_range": ("[actuator]\nforce_offset_N = -0.5\n", ["force_offset_N", "force range"]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_config(case: str, tmp_path: Path) -> None:
    text, needles = CASES[case]
    (tmp_path / "muscle.toml").write_text(text)
    proc = _run(["design", "muscle.toml", "--method", "A"], tmp_path)
    _assert_user_error(proc, tmp_path, "muscle.toml", *needles)


def test_missing_file(tmp_path: Path) -> None:
    proc = _run(["design", "nowhere.toml"], tmp_path)
    _assert_user_error(proc, tmp_path, "nowhere.toml", "no such config file", "paper-2x4")


@pytest.mark.parametrize(
    ("value", "needle"),
    [
        ("3,x", "'x' is not an ESA number"),
        ("9", "ESA 9 does not exist"),
        ("0", "ESA 0 does not exist"),
        ("3,3", "listed twice"),
        ("1,2,3,4,5,6,7,8", "every ESA is marked damaged"),
        (",", "comma-separated list"),
    ],
)
def test_bad_damaged(value: str, needle: str, tmp_path: Path) -> None:
    proc = _run(["design", "--damaged", value], tmp_path)
    _assert_user_error(proc, tmp_path, "--damaged", needle)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--alpha", "-1"], "--alpha -1.0"),
        (["--alpha", "0"], "--alpha 0.0"),
        (["--time-limit", "0"], "--time-limit"),
    ],
)
def test_bad_options(args: list[str], needle: str, tmp_path: Path) -> None:
    proc = _run(["design", *args], tmp_path)
    _assert_user_error(proc, tmp_path, needle)


def test_unknown_method_is_refused_by_the_parser(tmp_path: Path) -> None:
    proc = _run(["design", "--method", "Z"], tmp_path)
    _assert_user_error(proc, tmp_path, "invalid choice: 'Z'")


def test_infeasible_target(tmp_path: Path) -> None:
    """Disturbance on every ESA: adding ESAs only helps, so all 8 bound every selection; a
    target below what all 8 reach is proven infeasible."""
    (tmp_path / "muscle.toml").write_text(
        '[performance]\ndisturbance_model = "external"\n'
        "[design]\nmethod = \"C\"\nalpha = 0.1\ntarget_mu2 = 1e-4\n"
    )
    proc = _run(["design", "muscle.toml"], tmp_path, timeout=600)
    _assert_user_error(proc, tmp_path, "design.target_mu2", "Raise design.target_mu2")


def test_config_show_rejects_an_unknown_name(tmp_path: Path) -> None:
    proc = _run(["config", "--show", "paper-3x3"], tmp_path)
    _assert_user_error(proc, tmp_path, "paper-3x3", "no such config file")

"""The deviation bound of hil/compare.py, checked against a perturbed loop written out here.

The bound claims: the SIL loop is the designer's sampled loop plus per-tick errors eta (ADC),
xi (estimator rounding) and eps (force), and for a linear loop the deviation of state j is at
most sum_i |(Phi^i Gamma)_j| b.  Here the perturbed loop is simulated tick by tick, in the
firmware's order and independently of the bound's matrices: random errors stay inside the
bound, and the worst-case sign sequence reaches it exactly.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from designer.estimator import estimator_step
from designer.sampled import discretise
from firmware.testing import write_fixture
from hil.compare import (
    ErrorBudget,
    _gains,
    deviation_bound,
    linear_amplitude,
    reference,
)
from hil.design_file import load_design
from hil.errors import DesignFileError

N = 300


@pytest.fixture(scope="module")
def design(tmp_path_factory: pytest.TempPathFactory):
    path = write_fixture(tmp_path_factory.mktemp("design") / "design.json")
    return load_design(path)


def _perturbed(design, eta, xi, eps):
    """x at every tick of the linear loop with the given error sequences (no disturbance)."""
    gains = _gains(design)
    Ad, Bud = discretise(design.A, design.Bu, design.Ts)
    K, n = design.Ks[0], design.n_mass
    x = np.zeros(design.n_x)
    xh, vh = np.zeros(n), np.zeros(n)
    xs = np.zeros((eta.shape[0], design.n_x))
    for k in range(eta.shape[0]):
        xs[k] = x
        xh, vh = estimator_step(xh, vh, x[:n] + eta[k], gains)
        xh, vh = xh + xi[k, :n], vh + xi[k, n:]
        u = -K @ np.concatenate([xh, vh]) + eps[k]
        x = Ad @ x + Bud @ u
    return xs


def _budget(design) -> ErrorBudget:
    return ErrorBudget(
        eta_m=2e-5, xi_pos_m=3e-6, xi_vel_m_s=1e-4, eps_n=np.full(design.n_u, 2.3e-4), parts={}
    )


def _w(design, b: ErrorBudget):
    n = design.n_mass
    return (
        np.full(n, b.eta_m),
        np.concatenate([np.full(n, b.xi_pos_m), np.full(n, b.xi_vel_m_s)]),
        b.eps_n,
    )


def test_random_errors_stay_inside_the_bound(design) -> None:
    b = _budget(design)
    bound = deviation_bound(design, b, N)
    we, wx, wu = _w(design, b)
    rng = np.random.default_rng(11)
    for _ in range(3):
        xs = _perturbed(
            design,
            rng.uniform(-1, 1, (N, design.n_mass)) * we,
            rng.uniform(-1, 1, (N, design.n_x)) * wx,
            rng.uniform(-1, 1, (N, design.n_u)) * wu,
        )
        assert np.all(np.abs(xs).max(axis=0) <= bound)


def test_worst_case_signs_reach_the_bound(design) -> None:
    b = _budget(design)
    bound = deviation_bound(design, b, N)
    j = 3  # position of mass 3
    # find the worst sign sequence by probing the loop with unit errors (its impulse response)
    we, wx, wu = _w(design, b)
    widths = (design.n_mass, design.n_x, design.n_u)
    signs = [np.zeros((N, w)) for w in widths]
    for group, width in enumerate(widths):
        for c in range(width):
            errs = [np.zeros((N, w)) for w in widths]
            errs[group][0, c] = 1.0  # impulse at tick 0; by time invariance, shift it
            h = _perturbed(design, *errs)[:, j]  # response at ticks 0..N-1
            # error at tick k reaches tick N-1 through h[N-1-k]
            signs[group][:, c] = np.sign(h[::-1])
    xs = _perturbed(design, signs[0] * we, signs[1] * wx, signs[2] * wu)
    assert xs[N - 1, j] == pytest.approx(bound[j], rel=1e-9)


def test_linear_amplitude_keeps_the_reference_unsaturated_and_in_the_window(design) -> None:
    n = 2000
    a = linear_amplitude(design, n)
    assert a > 0
    ref = reference(design, n, a)
    assert not ref.saturated
    assert np.max(np.abs(ref.u)) <= 0.5 * design.max_force * (1 + 1e-12)
    ref2 = reference(design, n, 2.5 * a)
    assert ref2.saturated or np.max(np.abs(ref2.x[:, : design.n_mass])) > 0.02


def test_design_file_errors_name_the_key(tmp_path: Path, design) -> None:
    import json

    from hil.design_file import parse_design

    doc = json.loads(json.dumps(design.raw))
    del doc["model"]["Bu"]
    with pytest.raises(DesignFileError, match=r"model\.Bu"):
        parse_design(doc)
    doc = json.loads(json.dumps(design.raw))
    doc["periods"][0]["K"] = [[0.0] * 3]
    with pytest.raises(DesignFileError, match=r"periods\[0\].*K.*shape"):
        parse_design(doc)
    doc = json.loads(json.dumps(design.raw))
    doc["firmware"]["adc_channels"] = [0] * 16
    with pytest.raises(DesignFileError, match="adc_channels"):
        parse_design(doc)
    with pytest.raises(DesignFileError, match="no such design file"):
        load_design(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(DesignFileError, match="not valid JSON"):
        load_design(tmp_path / "bad.json")
    assert dataclasses.is_dataclass(design)

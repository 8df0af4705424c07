"""The SIL plant: its exact discretisation against closed forms and an ODE solver."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from designer.config import load_config
from designer.model import build_model
from hil.errors import DesignFileError
from hil.plant import Plant, discretise, zoh_disturbance_step_bound


def _oscillator(w0: float, m: float) -> tuple[np.ndarray, np.ndarray]:
    A = np.array([[0.0, 1.0], [-(w0**2), 0.0]])
    B = np.array([[0.0], [1.0 / m]])
    return A, B


def _closed_form_step(x0, v0, tk, Ts, u, a, w, w0, m):
    """x'' = -w0^2 x + (u + a cos(w t)) / m from (x0, v0) at tk, over Ts (w != w0)."""

    def xp(t):
        return a / (m * (w0**2 - w**2)) * math.cos(w * t) + u / (m * w0**2)

    def vp(t):
        return -w * a / (m * (w0**2 - w**2)) * math.sin(w * t)

    c0, s0 = x0 - xp(tk), v0 - vp(tk)
    x1 = xp(tk + Ts) + c0 * math.cos(w0 * Ts) + s0 / w0 * math.sin(w0 * Ts)
    v1 = vp(tk + Ts) - c0 * w0 * math.sin(w0 * Ts) + s0 * math.cos(w0 * Ts)
    return x1, v1


def test_exact_discretisation_matches_the_closed_form_of_a_forced_oscillator() -> None:
    m, w0, w, a, Ts = 2.94e-3, math.sqrt(0.343 / 2.94e-3), 0.7, 0.3, 0.002
    A, B = _oscillator(w0, m)
    plant = Plant(A, B, B, Ts, omega=w)
    plant.set_disturbance(np.array([a]))
    rng = np.random.default_rng(3)
    x, v = 1e-3, -2e-3
    plant.reset(np.array([x, v]))
    worst = 0.0
    for k in range(2000):
        u = float(rng.uniform(-0.1, 0.1))
        x, v = _closed_form_step(x, v, k * Ts, Ts, u, a, w, w0, m)
        got = plant.step(np.array([u]))
        worst = max(worst, abs(got[0] - x) / 1e-3, abs(got[1] - v) / 1e-2)
    # relative to the state's scale (mm, cm/s) after 2000 steps: only rounding remains
    assert worst < 1e-9, worst
    assert plant.t == pytest.approx(2000 * Ts, abs=0)


def test_exact_discretisation_matches_an_ode_solver_on_the_paper_network() -> None:
    cfg, _ = load_config(None)
    model = build_model(cfg)
    Ts, w = 1 / 500, 0.1
    plant = Plant(model.A, model.Bu, model.Bd_all, Ts, omega=w)
    amp = np.ones(model.n_u)
    plant.set_disturbance(amp)
    rng = np.random.default_rng(5)
    forces = rng.uniform(-0.15, 0.15, size=(25, model.n_u))
    x = np.zeros(model.n_x)
    for k, F in enumerate(forces):
        t0 = 3.0 + k * Ts  # start late so the cosine's phase matters

        def rhs(t, z, F=F):
            return model.A @ z + model.Bu @ F + model.Bd_all @ (amp * math.cos(w * t))

        sol = solve_ivp(rhs, (t0, t0 + Ts), x, method="DOP853", rtol=1e-12, atol=1e-15)
        x = sol.y[:, -1]
    plant.reset()
    plant.k = round(3.0 / Ts)
    for F in forces:
        got = plant.step(F)
    assert np.max(np.abs(got - x)) <= 1e-9 * max(1.0, np.max(np.abs(x)))


def test_zoh_disturbance_error_stays_inside_its_bound() -> None:
    m, w0, w, a, Ts = 2.94e-3, 10.8, 2.0, 1.0, 0.002
    A, B = _oscillator(w0, m)
    exact = discretise(A, B, B, Ts, w, "exact")
    zoh = discretise(A, B, B, Ts, w, "zoh")
    bound = zoh_disturbance_step_bound(A, B[:, 0], Ts, w, a)
    worst = 0.0
    for tk in np.linspace(0, 10, 400):
        de = exact.Gc[:, 0] * a * math.cos(w * tk) + exact.Gs[:, 0] * a * math.sin(w * tk)
        dz = zoh.Gc[:, 0] * a * math.cos(w * tk)
        worst = max(worst, float(np.linalg.norm(de - dz)))
    assert 0 < worst <= bound
    assert worst > bound / 10  # the bound is not vacuous


def test_zero_frequency_makes_both_modes_equal() -> None:
    A, B = _oscillator(5.0, 1.0)
    e, z = discretise(A, B, B, 0.01, 0.0, "exact"), discretise(A, B, B, 0.01, 0.0, "zoh")
    np.testing.assert_allclose(e.Gc, z.Gc, rtol=1e-14)
    np.testing.assert_allclose(e.Gc, e.Bud, rtol=1e-14)


def test_plant_rejects_bad_shapes() -> None:
    A, B = _oscillator(5.0, 1.0)
    with pytest.raises(DesignFileError, match="n rows"):
        Plant(A, np.ones((3, 1)), B, 0.01, 0.0)
    plant = Plant(A, B, B, 0.01, 0.0)
    with pytest.raises(DesignFileError, match="x0 needs 2"):
        plant.reset(np.zeros(3))
    with pytest.raises(DesignFileError, match="disturbance weights"):
        plant.set_disturbance(np.zeros(2))
    with pytest.raises(DesignFileError, match="'exact' or 'zoh'"):
        Plant(A, B, B, 0.01, 0.0, disturbance="rk4")  # type: ignore[arg-type]

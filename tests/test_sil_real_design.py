"""The SIL on a real design: the built-in example designed by ``exo design --method A``.

This is what ``exo sil`` with no DESIGN.json runs (hil/default_design.py).  At an amplitude
that keeps the loop linear every check applies and holds, ||p(t)||_2 <= mu rho included; at
the paper's amplitude (1 N per ESA, six times the ESAs' 0.166 N force range) the loop
saturates and the firmware ends in the sensor-range safe state within a few ticks.
"""

from __future__ import annotations

import pytest

from hil.build import build_sil
from hil.design_file import load_design
from hil.run import SilOptions, run_sil
from hil.testing import shared_default_design
from hil.wire import load_spec


@pytest.fixture(scope="module")
def real(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("sil_real")
    path = shared_default_design(tmp_path_factory.getbasetemp())  # = hil.default_design
    return path, build_sil(path, tmp)


def test_every_check_holds_on_the_designed_loop_at_a_linear_amplitude(real) -> None:
    path, build = real
    design = load_design(path)
    assert design.mus[0] > 0 and design.disturbance_amplitude == 1.0
    result = run_sil(path, None, SilOptions(duration_s=20.0, amplitude="linear"), build)
    checks = result.report["checks"]
    assert set(checks) == {
        "deviation_within_bound", "firmware_arithmetic_within_rounding", "p_within_mu_rho"
    }
    assert all(c["applies"] and c["ok"] for c in checks.values()), checks
    assert result.report["p_norm_max"] <= design.mus[0] * design.rho
    assert 0 < result.dev.ratio < 1
    assert result.report["notes"] == []
    assert result.report["first_safe_tick"] is None


def test_the_papers_amplitude_saturates_and_ends_in_the_sensor_range_safe_state(real) -> None:
    path, build = real
    result = run_sil(path, None, SilOptions(duration_s=0.5), build)
    report = result.report
    assert report["disturbance_amplitude_N"] == 1.0
    assert result.dev is not None and result.dev.saturated
    assert not report["checks"]["deviation_within_bound"]["applies"]
    assert report["first_safe_tick"] is not None and report["first_safe_tick"] <= 20
    assert report["fault_word_max"] & load_spec().faults["sensor_range"]
    assert any("force range" in n for n in report["notes"])
    assert not result.ok  # ||p|| leaves mu rho once the bridges are off: reported, exit 1

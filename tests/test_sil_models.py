"""The board models of the SIL harness: ADC quantisation and calibration, PWM to force."""

from __future__ import annotations

import numpy as np
import pytest

from hil.actuator import ActuatorModel
from hil.adc import ADC_MAX, AdcModel
from hil.design_file import AdcCalibration
from hil.errors import DesignFileError

CAL = AdcCalibration(
    zero_count=511.5,
    metres_per_count=4e-5,
    valid_min_count=8,
    valid_max_count=1015,
    channels=tuple(range(15, -1, -1)),  # reversed, so the channel map is exercised
)


def test_adc_quantisation_error_is_at_most_half_a_count_inside_the_range() -> None:
    adc = AdcModel(CAL)
    rng = np.random.default_rng(1)
    span = 500 * CAL.metres_per_count
    for _ in range(200):
        x = rng.uniform(-span, span, 16)
        back = adc.to_position(adc.counts(x).copy())
        assert np.max(np.abs(back - x)) <= CAL.metres_per_count / 2 + 1e-15
    # the rest position x = 0 reads half a count high (zero_count is between two codes)
    c = adc.counts(np.zeros(16))
    assert np.all(c == 512)


def test_adc_transitions_sit_at_half_counts_and_the_channel_map_is_applied() -> None:
    adc = AdcModel(CAL)
    x = np.zeros(16)
    lsb = CAL.metres_per_count
    x[0] = (600 - 511.5 - 0.5 + 1e-9) * lsb  # just above the 599/600 transition
    x[1] = (600 - 511.5 - 0.5 - 1e-9) * lsb  # just below it
    c = adc.counts(x)
    assert c[15] == 600 and c[14] == 599  # mass 0 on channel 15, mass 1 on 14


def test_adc_clips_to_ten_bits() -> None:
    adc = AdcModel(CAL)
    x = np.zeros(16)
    x[3], x[4] = 1.0, -1.0
    c = adc.counts(x)
    assert c[12] == ADC_MAX and c[11] == 0
    assert c.dtype == np.uint16


def test_adc_noise_is_seeded_and_has_the_requested_spread() -> None:
    x = np.full(16, 0.5e-3)
    a = [AdcModel(CAL, noise_std_m=2e-4, seed=7).counts(x).copy() for _ in range(2)]
    np.testing.assert_array_equal(a[0], a[1])
    adc = AdcModel(CAL, noise_std_m=2e-4, seed=8)
    samples = np.array([adc.to_position(adc.counts(x).copy()) for _ in range(3000)])
    assert samples.std() == pytest.approx(2e-4, rel=0.05)
    assert samples.mean() == pytest.approx(0.5e-3, abs=1e-5)


def test_adc_hold_and_release() -> None:
    adc = AdcModel(CAL)
    adc.counts(np.full(16, 1e-3))
    adc.hold(15)  # stuck at its last reading
    adc.hold(2, 0)  # out of range
    c = adc.counts(np.full(16, 2e-3)).copy()
    assert c[15] == 537 and c[2] == 0 and c[14] == 562
    adc.release(15)
    assert adc.counts(np.full(16, 2e-3))[15] == 562
    with pytest.raises(DesignFileError, match="channel 16"):
        adc.hold(16)
    with pytest.raises(DesignFileError, match=r"0\.\.1023"):
        adc.hold(1, 2000)


def test_force_voltage_map_with_mirrored_offset() -> None:
    act = ActuatorModel(top=400, supply_voltage=12.0, force_per_volt=0.0146, force_offset=-0.0088)
    duty = np.array([400, 400, 200, 0, 1, 400, 100, 300])
    direction = np.array([0, 1, 0, 0, 1, 0, 1, 1])
    F = act.force(duty, direction, enable=1)
    expect = np.array(
        [
            0.0146 * 12 - 0.0088,
            -(0.0146 * 12 - 0.0088),
            0.0146 * 6 - 0.0088,
            0.0,
            -(0.0146 * 0.03 - 0.0088),
            0.0146 * 12 - 0.0088,
            -(0.0146 * 3 - 0.0088),
            -(0.0146 * 9 - 0.0088),
        ]
    )
    np.testing.assert_allclose(F, expect, rtol=1e-12)
    assert act.force_lsb == pytest.approx(0.0146 * 12 / 400)
    assert np.all(act.force(duty, direction, enable=0) == 0.0)


def test_actuator_rejects_a_bad_top() -> None:
    with pytest.raises(DesignFileError, match="TOP"):
        ActuatorModel(top=0, supply_voltage=12.0, force_per_volt=0.0146, force_offset=-0.0088)


def test_the_fast_scaled_conversion_equals_the_reference_quantiser() -> None:
    from hil.plant import Plant

    adc = AdcModel(CAL)
    n_x = 32
    A = -np.eye(n_x) * 0.1
    plant = Plant(A, np.zeros((n_x, 1)), np.zeros((n_x, 1)), 0.002, 0.0)
    plant.set_output_map(*adc.scaled_map(n_x))
    rng = np.random.default_rng(9)
    span = 600 * CAL.metres_per_count  # beyond the window, so both clip
    fast = np.zeros(16, dtype=np.uint16)
    slow = np.zeros(16, dtype=np.uint16)
    for _ in range(300):
        x0 = np.concatenate([rng.uniform(-span, span, 16), np.zeros(16)])
        plant.reset(x0)
        plant.step(np.zeros(1))  # y is computed by the step's product
        adc.convert_scaled(plant.y, fast)
        adc.counts_into(plant.x[:16], slow)
        np.testing.assert_array_equal(fast, slow)


def test_the_table_lookup_of_the_hot_path_equals_the_force_voltage_map() -> None:
    act = ActuatorModel(top=799, supply_voltage=12.0, force_per_volt=0.0146, force_offset=-0.0088)
    rng = np.random.default_rng(4)
    out = np.zeros(8)
    for _ in range(200):
        duty = rng.integers(0, 800, 8).astype(np.int16)
        direction = rng.integers(0, 2, 8).astype(np.uint8)
        act.force_into(duty, direction, out)
        np.testing.assert_array_equal(out, act.force(duty, direction, 1))
        np.testing.assert_array_equal(act.force_fast(duty, direction, 1), out)
    assert np.all(act.force_fast(duty, direction, 0) == 0.0)

"""The estimator bandwidth's trade-off for one design: stability with the board's delay
against the force noise the sensors cause.

``firmware.estimator_bandwidth_hz`` is the lever of the loop the board runs: a slow
alpha-beta filter lags, and with the board's sample-to-force delay the loop can go unstable
(25 Hz on the paper's method-A design: spectral radius 1.014); a fast one differentiates more
of the sensors' noise into the velocity estimate and the forces (designer/noise.py).  This
sweeps the bandwidth for the gains the firmware stores, so that a lab sees where its setting
sits between the two: the spectral radius without and with the delay, the certified bound
of the board's loop (designer/board_certificate.py: the lag costs performance long before it
costs stability) and the largest force noise, per bandwidth.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from designer.board_certificate import board_bound
from designer.estimator import alpha_beta_gains
from designer.model import Model
from designer.noise import sensor_noise_response
from designer.sampled import augmented_loop, spectral_radius

__all__ = ["BANDWIDTHS_HZ", "BandwidthPoint", "estimator_sweep"]

# log-spaced over what an alpha-beta filter at a few hundred Hz can be asked for
BANDWIDTHS_HZ = (10.0, 15.0, 20.0, 25.0, 30.0, 40.0, 50.0, 60.0, 80.0, 100.0, 125.0)


@dataclass(frozen=True)
class BandwidthPoint:
    bandwidth_hz: float
    spectral_radius: float
    spectral_radius_delayed: float   # NaN where the board's delay is not modelled
    mu_board: float                  # certified ||p|| / rho of the board's loop; inf: unstable
    max_force_rms_N: float           # inf where the loop (as the board runs it) is unstable
    max_force_rms_fraction: float

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def estimator_sweep(
    model: Model,
    K: object,
    gamma: object,
    *,
    rate_hz: float,
    delay_s: float,
    rho: float,
    sensor_rms_m: float,
    force_range_N: float,
    bandwidths_hz: tuple[float, ...] = BANDWIDTHS_HZ,
) -> list[BandwidthPoint]:
    """One point per bandwidth below the Nyquist frequency; ``delay_s`` NaN: no delay model
    (the noise is then taken in the undelayed loop)."""
    points = []
    for bw in bandwidths_hz:
        if not bw < rate_hz / 2:
            continue
        gains = alpha_beta_gains(bw, rate_hz)
        radius = spectral_radius(augmented_loop(model, K, gamma, gains))
        delayed = (spectral_radius(augmented_loop(model, K, gamma, gains, delay_s=delay_s))
                   if 0 < delay_s <= gains.Ts else float("nan"))
        stable = radius < 1 and not delayed >= 1
        tau = delay_s if np.isfinite(delayed) else 0.0
        noise = sensor_noise_response(
            model, K, gamma, gains, sensor_rms_m=sensor_rms_m, force_range_N=force_range_N,
            delay_s=tau) if stable else None
        bound = board_bound(model, K, gamma, gains, rho=rho, delay_s=tau) if stable else None
        points.append(BandwidthPoint(
            bandwidth_hz=bw, spectral_radius=radius, spectral_radius_delayed=delayed,
            mu_board=np.inf if bound is None else bound.mu_board,
            max_force_rms_N=np.inf if noise is None else noise.max_force_rms_N,
            max_force_rms_fraction=np.inf if noise is None else noise.max_force_rms_fraction,
        ))
    return points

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

from designer.board_certificate import BoardBound, board_bound
from designer.estimator import AlphaBeta, alpha_beta_gains
from designer.model import Model
from designer.noise import NoiseResponse, sensor_noise_response
from designer.sampled import augmented_loop, spectral_radius

__all__ = ["BANDWIDTHS_HZ", "BandwidthPoint", "LoopAtBandwidth", "estimator_sweep", "loop_at"]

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


@dataclass(frozen=True)
class LoopAtBandwidth:
    """The loop the board runs with one estimator: stable without and with the delay, and
    where it is, its certified bound and its response to the sensors' noise."""

    gains: AlphaBeta
    spectral_radius: float
    spectral_radius_delayed: float   # NaN where the board's delay is not modelled
    board: BoardBound | None
    noise: NoiseResponse | None

    def point(self) -> BandwidthPoint:
        b, n = self.board, self.noise
        return BandwidthPoint(
            bandwidth_hz=self.gains.bandwidth_hz, spectral_radius=self.spectral_radius,
            spectral_radius_delayed=self.spectral_radius_delayed,
            mu_board=np.inf if b is None else b.mu_board,
            max_force_rms_N=np.inf if n is None else n.max_force_rms_N,
            max_force_rms_fraction=np.inf if n is None else n.max_force_rms_fraction,
        )


def loop_at(
    model: Model,
    K: object,
    gamma: object,
    gains: AlphaBeta,
    *,
    delay_s: float,
    rho: float,
    sensor_rms_m: float,
    force_range_N: float,
) -> LoopAtBandwidth:
    """The loop with these estimator gains; ``delay_s`` NaN: no delay model (the bound and
    the noise are then taken in the undelayed loop)."""
    radius = spectral_radius(augmented_loop(model, K, gamma, gains))
    delayed = (spectral_radius(augmented_loop(model, K, gamma, gains, delay_s=delay_s))
               if 0 < delay_s <= gains.Ts else float("nan"))
    if not (radius < 1 and not delayed >= 1):
        return LoopAtBandwidth(gains, radius, delayed, None, None)
    tau = delay_s if np.isfinite(delayed) else 0.0
    return LoopAtBandwidth(
        gains, radius, delayed,
        board=board_bound(model, K, gamma, gains, rho=rho, delay_s=tau),
        noise=sensor_noise_response(model, K, gamma, gains, sensor_rms_m=sensor_rms_m,
                                    force_range_N=force_range_N, delay_s=tau),
    )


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
    known: LoopAtBandwidth | None = None,
) -> list[BandwidthPoint]:
    """One point per bandwidth below the Nyquist frequency (:func:`loop_at`), in order;
    ``known``, the loop already evaluated at its own bandwidth, is included, not redone."""
    done = {} if known is None else {known.gains.bandwidth_hz: known.point()}
    for bw in bandwidths_hz:
        if bw < rate_hz / 2 and bw not in done:
            done[bw] = loop_at(model, K, gamma, alpha_beta_gains(bw, rate_hz),
                               delay_s=delay_s, rho=rho, sensor_rms_m=sensor_rms_m,
                               force_range_N=force_range_N).point()
    return [done[bw] for bw in sorted(done)]

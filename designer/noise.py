"""What sensor noise does to the loop the firmware runs: force chatter and estimate noise.

The alpha-beta estimator differentiates the positions, so its bandwidth sets how much of the
sensors' noise reaches the velocity estimate and, through u = -K x̂, the bridges: a faster
estimator tolerates more loop delay (designer/verify.py) but passes more noise.  With white
measurement noise n_k of standard deviation sigma on every sensor (the 10-bit ADC's
quantisation alone is sigma = metres_per_count / sqrt(12); a lab enters its sensors' measured
noise as ``[firmware.adc] noise_counts_rms``), the linear sampled loop
z_{k+1} = Phi z_k + N n_k (designer/sampled.loop_matrices) settles to the covariance Sigma of
Sigma = Phi Sigma Phi' + sigma^2 N N' (a discrete Lyapunov equation), and the estimate
e_k = E z_k + G n_k has covariance E Sigma E' + sigma^2 G G', the forces K (that) K'.

The result is exact for the linear loop (no saturation, noise independent of the state),
which is what quantisation noise is for signals that move many counts per tick.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla

from designer.estimator import AlphaBeta
from designer.model import Model
from designer.sampled import loop_matrices, spectral_radius

__all__ = ["NoiseResponse", "sensor_noise_response"]


@dataclass(frozen=True)
class NoiseResponse:
    """Steady-state RMS responses of the sampled loop to white noise on every sensor."""

    sensor_rms_m: float
    force_rms_N: list[float]          # per ESA (0 for an undriven one)
    max_force_rms_N: float
    max_force_rms_fraction: float     # of the per-ESA force range
    max_velocity_estimate_rms_m_s: float
    max_position_rms_m: float         # the plant's own masses
    delay_s: float                    # the sample-to-force delay the loop was taken with

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def sensor_noise_response(
    model: Model,
    K: object,
    gamma: object,
    gains: AlphaBeta,
    *,
    sensor_rms_m: float,
    force_range_N: float,
    delay_s: float = 0.0,
) -> NoiseResponse | None:
    """The loop's RMS responses to the sensor noise; None when the loop is not stable."""
    lm = loop_matrices(model, K, gamma, gains, delay_s)
    if not spectral_radius(lm.Phi) < 1.0:
        return None
    var = sensor_rms_m**2
    Sigma = sla.solve_discrete_lyapunov(lm.Phi, var * (lm.N @ lm.N.T))
    cov_e = lm.E @ Sigma @ lm.E.T + var * (lm.G @ lm.G.T)
    force = np.sqrt(np.maximum(np.diag(lm.K @ cov_e @ lm.K.T), 0.0))
    n_m = model.n_mass
    vel = np.sqrt(np.maximum(np.diag(cov_e)[n_m:], 0.0))
    pos = np.sqrt(np.maximum(np.diag(Sigma)[:n_m], 0.0))
    top = float(np.max(force)) if force.size else 0.0
    return NoiseResponse(
        sensor_rms_m=float(sensor_rms_m),
        force_rms_N=[float(f) for f in force],
        max_force_rms_N=top,
        max_force_rms_fraction=top / force_range_N if force_range_N > 0 else math.inf,
        max_velocity_estimate_rms_m_s=float(np.max(vel)),
        max_position_rms_m=float(np.max(pos)),
        delay_s=float(delay_s),
    )

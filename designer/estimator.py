"""The velocity estimator the firmware runs: one alpha-beta filter per position sensor.

The firmware measures only the 16 coil positions.  Per sensor, at every control tick,

    r  = y - (x̂ + Ts v̂)          (innovation against the one-step prediction)
    x̂+ = x̂ + Ts v̂ + a r
    v̂+ = v̂ + (b / Ts) r

The estimation error of a constant-velocity target evolves with the matrix
[[1 - a, (1 - a) Ts], [-b / Ts, 1 - b]], whose characteristic polynomial is
z^2 - (2 - a - b) z + (1 - a).  We choose it *critically damped* with a double pole at
z = lambda = exp(-2 pi f_bw Ts), the sampled image of a critically damped continuous pair at
s = -2 pi f_bw: matching (z - lambda)^2 gives

    a = 1 - lambda^2,   b = (1 - lambda)^2.

Critical damping gives the fastest error decay without overshoot in the velocity estimate,
which the gain K (tens of N per m/s) would otherwise amplify into force spikes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from designer.exceptions import ConfigError

__all__ = ["AlphaBeta", "alpha_beta_gains", "estimator_matrices", "estimator_step"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class AlphaBeta:
    """Gains of the per-sensor alpha-beta filter.

    Attributes
    ----------
    alpha, beta : float
        The gains a and b of the update above (dimensionless).
    rate_hz : float
        Control (and estimator) rate; Ts = 1 / rate_hz.
    bandwidth_hz : float
        The f_bw the pole was placed from.
    pole : float
        The double pole lambda of the error dynamics (0 < lambda < 1).
    """

    alpha: float
    beta: float
    rate_hz: float
    bandwidth_hz: float
    pole: float

    @property
    def Ts(self) -> float:
        return 1.0 / self.rate_hz


def alpha_beta_gains(bandwidth_hz: float, rate_hz: float) -> AlphaBeta:
    """Critically damped alpha-beta gains for a bandwidth at a sampling rate.

    Raises
    ------
    ConfigError
        If the bandwidth is not below the Nyquist frequency (the filter could not track).
    """
    if not 0 < bandwidth_hz < rate_hz / 2:
        raise ConfigError(
            f"firmware.estimator_bandwidth_hz ({bandwidth_hz}) must be positive and below half "
            f"the control rate ({rate_hz / 2} Hz); lower it or raise firmware.control_rate_hz"
        )
    lam = math.exp(-2.0 * math.pi * bandwidth_hz / rate_hz)
    return AlphaBeta(
        alpha=1.0 - lam * lam,
        beta=(1.0 - lam) ** 2,
        rate_hz=float(rate_hz),
        bandwidth_hz=float(bandwidth_hz),
        pole=lam,
    )


def estimator_step(
    xhat: Array, vhat: Array, y: Array, gains: AlphaBeta
) -> tuple[Array, Array]:
    """One tick of every sensor's filter (vectorised over sensors); returns (x̂+, v̂+)."""
    Ts = gains.Ts
    pred = xhat + Ts * vhat
    r = y - pred
    return pred + gains.alpha * r, vhat + (gains.beta / Ts) * r


def estimator_matrices(n_sensors: int, gains: AlphaBeta) -> tuple[Array, Array]:
    """(F, G) with [x̂; v̂]+ = F [x̂; v̂] + G y, the filter bank as one linear system."""
    Ts, a, b = gains.Ts, gains.alpha, gains.beta
    eye = np.eye(n_sensors)
    F = np.block([[(1 - a) * eye, (1 - a) * Ts * eye], [-(b / Ts) * eye, (1 - b) * eye]])
    G = np.vstack([a * eye, (b / Ts) * eye])
    return F, G

"""Plots of a SIL run, drawn headless (Agg) into PNG files.

One figure, five panels sharing the time axis: positions (SIL against the designer's
reference), the estimate of one position, the forces, ||p(t)||_2 against its bound mu rho,
and the firmware's period, flags and fault word; a sixth with the coil temperatures when the
design has a thermal model.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from designer.sampled import SampledTrace
from hil.lockstep import SilTrace

__all__ = ["plot_run"]


def plot_run(
    path: Path,
    sil: SilTrace,
    ref: SampledTrace | None,
    p_norm: NDArray[np.float64],
    p_bound: float,
    title: str,
    temperatures_C: NDArray[np.float64] | None = None,
    temperature_limit_C: float | None = None,
) -> None:
    """Draw the run into ``path`` (PNG); a sixth panel of coil temperatures when given."""
    n_m = sil.x.shape[1] // 2
    rows = 5 if temperatures_C is None else 6
    fig, ax = plt.subplots(rows, 1, figsize=(10, 2.6 * rows), sharex=True)
    t = sil.t
    for i in range(n_m):
        ax[0].plot(t, sil.x[:, i] * 1e3, lw=0.8)
    if ref is not None:
        n = min(len(ref.t), len(t))
        ax[0].plot(ref.t[:n], ref.x[:n, :n_m] * 1e3, "k:", lw=0.6)
    ax[0].set_ylabel("position, mm")
    ax[0].set_title(f"{title}: SIL (colour) vs designer sampled loop (dotted)")
    j = int(np.argmax(np.max(np.abs(sil.x[:, :n_m]), axis=0)))
    ax[1].plot(t, sil.x[:, j] * 1e3, label=f"x{j} true")
    ax[1].plot(t, sil.x_hat_si()[:, j] * 1e3, label=f"x{j} estimate", lw=0.8)
    ax[1].set_ylabel("mm")
    ax[1].legend(loc="upper right")
    ax[2].plot(t, sil.force, lw=0.8)
    ax[2].set_ylabel("force applied, N")
    ax[3].plot(t, p_norm, label="||p(t)||2 (SIL)")
    ax[3].axhline(p_bound, color="r", ls="--", label="mu rho")
    ax[3].set_ylabel("||p||2")
    ax[3].legend(loc="upper right")
    ax[4].step(t, sil.period, where="post", label="period")
    ax[4].step(t, sil.flags, where="post", label="flags")
    ax[4].step(t, sil.fault, where="post", label="fault")
    ax[4].step(t, sil.enable, where="post", label="enable")
    ax[4].set_ylabel("firmware")
    ax[4].legend(loc="upper right")
    if temperatures_C is not None:
        for i in range(temperatures_C.shape[1]):
            ax[5].plot(t, temperatures_C[:, i], lw=0.8, label=f"ESA {i + 1}")
        if temperature_limit_C is not None:
            ax[5].axhline(temperature_limit_C, color="r", ls="--", label="limit")
        ax[5].set_ylabel("coil, C")
        ax[5].legend(loc="upper right", ncol=3, fontsize="small")
    ax[-1].set_xlabel("t, s")
    fig.tight_layout()
    fig.savefig(path, dpi=90, format="png")
    plt.close(fig)

"""Write a SIL run to disk: CSV (one row per tick), NPZ (every array), all or nothing.

Files are first written under temporary names in the output folder and renamed into place
only when every one of them is complete, so an interrupted run never leaves a partial trace
that a later script could mistake for a result.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from hil.errors import DesignFileError
from hil.lockstep import SilTrace

__all__ = ["atomic_outputs", "trace_columns", "trace_writers", "write_trace"]


def atomic_outputs(out_dir: Path, writers: dict[str, Callable[[Path], None]]) -> list[Path]:
    """Run ``writers[name](tmp_path)`` for every file, then rename all into ``out_dir``.

    On any error every temporary file is removed and nothing is renamed.
    """
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DesignFileError(f"--out {out_dir}: cannot create the folder ({exc})") from None
    tmp: dict[str, Path] = {}
    try:
        for name, write in writers.items():
            path = out_dir / f".{name}.partial-{os.getpid()}"
            tmp[name] = path
            write(path)
        final = []
        for name, path in tmp.items():
            target = out_dir / name
            os.replace(path, target)
            final.append(target)
        return final
    finally:
        for path in tmp.values():
            path.unlink(missing_ok=True)


def trace_columns(trace: SilTrace, p_norm: NDArray[np.float64]) -> dict[str, NDArray]:
    """The trace as named columns (SI units), in CSV order."""
    cols: dict[str, NDArray] = {
        "tick": np.arange(trace.t.shape[0]),
        "t_s": trace.t,
        "micros": trace.micros,
        "period": trace.period,
        "flags": trace.flags,
        "fault": trace.fault,
        "enable": trace.enable,
    }
    n_x, n_u = trace.x.shape[1], trace.u.shape[1]
    xh = trace.x_hat_si()
    u = trace.u_si()
    for i in range(n_x):
        cols[f"x{i}"] = trace.x[:, i]
    for i in range(n_x):
        cols[f"xhat{i}"] = xh[:, i]
    for i in range(n_u):
        cols[f"u{i}_N"] = u[:, i]
    for i in range(n_u):
        cols[f"force{i}_N"] = trace.force[:, i]
    for i in range(n_u):
        cols[f"duty{i}"] = trace.duty[:, i]
    for i in range(n_u):
        cols[f"dir{i}"] = trace.direction[:, i]
    for i in range(trace.adc.shape[1]):
        cols[f"adc{i}"] = trace.adc[:, i]
    cols["p_norm"] = p_norm
    return cols


def trace_writers(
    trace: SilTrace, p_norm: NDArray[np.float64], extra: dict[str, NDArray]
) -> dict[str, Callable[[Path], None]]:
    """Writers of ``sil_trace.csv`` and ``sil_trace.npz`` (raw integers and SI arrays)."""
    cols = trace_columns(trace, p_norm)

    def write_csv(path: Path) -> None:
        names = list(cols)
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(names)
            data = [cols[n] for n in names]
            for k in range(trace.t.shape[0]):
                w.writerow([repr(float(c[k])) if c.dtype.kind == "f" else int(c[k]) for c in data])

    def write_npz(path: Path) -> None:
        with path.open("wb") as fh:
            np.savez_compressed(
                fh,
                t=trace.t,
                x=trace.x,
                x_hat_raw=trace.x_hat,
                x_hat=trace.x_hat_si(),
                u_raw=trace.u,
                u=trace.u_si(),
                force=trace.force,
                duty=trace.duty,
                direction=trace.direction,
                enable=trace.enable,
                period=trace.period,
                flags=trace.flags,
                fault=trace.fault,
                micros=trace.micros,
                adc=trace.adc,
                p_norm=p_norm,
                **extra,
            )

    return {"sil_trace.csv": write_csv, "sil_trace.npz": write_npz}


def write_trace(
    trace: SilTrace, p_norm: NDArray[np.float64], out_dir: Path, extra: dict[str, NDArray]
) -> list[Path]:
    """Write the trace files atomically into ``out_dir``."""
    return atomic_outputs(out_dir, trace_writers(trace, p_norm, extra))

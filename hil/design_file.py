"""Read the parts of ``design.json`` the SIL harness needs, checked up front.

The harness never re-derives the model: it takes the continuous plant (A, Bu, Bd), the
firmware's calibration and the scenario from the one artefact the designer wrote, so the
plant it simulates is the plant the gains were designed for.  Every missing key or wrong
shape is reported with its JSON path and what to do (:class:`~hil.errors.DesignFileError`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.errors import DesignFileError

__all__ = ["AdcCalibration", "SilDesign", "load_design", "parse_design"]

Array = NDArray[np.float64]
_FIX = "re-create it with `exo design ... --out DIR`"


@dataclass(frozen=True)
class AdcCalibration:
    """counts = zero_count + x / metres_per_count (10 bit); readings outside the window fault."""

    zero_count: float
    metres_per_count: float
    valid_min_count: int
    valid_max_count: int
    channels: tuple[int, ...]  # channels[i] is the ADC channel that reads mass i


@dataclass(frozen=True)
class SilDesign:
    """What the harness needs of one design, in SI units.

    Attributes
    ----------
    A, Bu, Bd : continuous plant, x' = A x + Bu F + Bd d (Bd: every ESA disturbed).
    C, D : performance output p = C x + D u.
    Ts : control period (1 / control rate), s.
    gammas, Ks, mus : per period: selection, gain (u = -K x), certified mu.
    """

    source: str
    raw: dict[str, Any]
    design_hash: str
    A: Array
    Bu: Array
    Bd: Array
    C: Array
    D: Array
    n_mass: int
    Ts: float
    control_rate_hz: int
    gammas: tuple[NDArray[np.bool_], ...]
    Ks: tuple[Array, ...]
    mus: tuple[float, ...]
    schedule_order: tuple[int, ...]
    schedule_dwell_s: tuple[float, ...]
    force_per_volt: float
    force_offset: float
    supply_voltage: float
    max_force: float
    compensate_offset: bool
    adc: AdcCalibration
    rho: float
    disturbance_model: str
    disturbance_amplitude: float
    disturbance_omega: float
    t_end_s: float
    heartbeat_timeout_ms: int
    telemetry_decimation: int
    est_alpha: float
    est_beta: float
    est_rate_hz: float

    @property
    def n_x(self) -> int:
        return int(self.A.shape[0])

    @property
    def n_u(self) -> int:
        return int(self.Bu.shape[1])

    def disturbance_mask(self, period: int) -> NDArray[np.bool_]:
        """Channels the external disturbance d(t) acts on during ``period``.

        Follows the design's disturbance model, as the designer's own simulation does:
        ``actuator`` (the force error of the driven ESAs, Bd = Bu Gamma) or ``external``
        (every ESA).
        """
        if self.disturbance_model == "actuator":
            return self.gammas[period].copy()
        return np.ones(self.n_u, dtype=bool)


def _get(doc: dict[str, Any], path: str, source: str) -> Any:
    node: Any = doc
    for part in path.split("."):
        if not isinstance(node, dict) or part not in node:
            raise DesignFileError(f"{source}: key `{path}` is missing; {_FIX}")
        node = node[part]
    return node


def _matrix(
    doc: dict[str, Any], path: str, source: str, shape: tuple[int | None, int | None]
) -> Array:
    value = _get(doc, path, source)
    try:
        m = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise DesignFileError(f"{source}: `{path}` is not a numeric matrix; {_FIX}") from None
    if m.ndim != 2 or any(
        want is not None and got != want for got, want in zip(m.shape, shape, strict=True)
    ):
        want = " x ".join("?" if s is None else str(s) for s in shape)
        raise DesignFileError(
            f"{source}: `{path}` has shape {m.shape}, expected {want} (lists of rows); {_FIX}"
        )
    if not np.all(np.isfinite(m)):
        raise DesignFileError(f"{source}: `{path}` holds NaN or infinite entries; {_FIX}")
    return m


def _number(doc: dict[str, Any], path: str, source: str, *, positive: bool = False) -> float:
    value = _get(doc, path, source)
    if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
        raise DesignFileError(f"{source}: `{path}` must be a finite number, got {value!r}; {_FIX}")
    if positive and value <= 0:
        raise DesignFileError(f"{source}: `{path}` must be positive, got {value!r}; {_FIX}")
    return float(value)


def parse_design(doc: dict[str, Any], source: str = "design.json") -> SilDesign:
    """Check a parsed design.json and extract the harness's view of it.

    Raises
    ------
    DesignFileError
        naming the first missing key or wrong shape.
    """
    if not isinstance(doc, dict):
        raise DesignFileError(f"{source}: the top level must be a JSON object; {_FIX}")
    version = _get(doc, "schema_version", source)
    if version != 1:
        raise DesignFileError(
            f"{source}: schema_version is {version!r}, this harness reads version 1; {_FIX}"
        )
    A = _matrix(doc, "model.A", source, (None, None))
    n_x = A.shape[0]
    if A.shape[1] != n_x or n_x % 2:
        raise DesignFileError(
            f"{source}: `model.A` must be square of even size, got {A.shape}; {_FIX}"
        )
    Bu = _matrix(doc, "model.Bu", source, (n_x, None))
    n_u = Bu.shape[1]
    Bd = _matrix(doc, "model.Bd", source, (n_x, n_u))
    C = _matrix(doc, "model.C", source, (None, n_x))
    D = _matrix(doc, "model.D", source, (C.shape[0], n_u))
    periods = _get(doc, "periods", source)
    if not isinstance(periods, list) or not periods:
        raise DesignFileError(f"{source}: `periods` must be a non-empty list; {_FIX}")
    gammas, Ks, mus = [], [], []
    for j, entry in enumerate(periods):
        if not isinstance(entry, dict):
            raise DesignFileError(f"{source}: `periods[{j}]` must be an object; {_FIX}")
        g = np.asarray(entry.get("gamma"))
        if g.shape != (n_u,) or not np.all((g == 0) | (g == 1)):
            raise DesignFileError(
                f"{source}: `periods[{j}].gamma` must be {n_u} entries of 0/1, "
                f"got {g.tolist()}; {_FIX}"
            )
        gammas.append(g.astype(bool))
        Ks.append(_matrix(entry, "K", f"{source}: periods[{j}]", (n_u, n_x)))
        mus.append(_number(entry, "mu", f"{source}: periods[{j}]"))
    order = tuple(int(i) for i in _get(doc, "schedule.order", source))
    if not order or any(not 0 <= i < len(periods) for i in order):
        raise DesignFileError(
            f"{source}: `schedule.order` must list period indices 0..{len(periods) - 1}; {_FIX}"
        )
    dwell = tuple(float(v) for v in _get(doc, "schedule.dwell_s", source))
    if len(dwell) != len(order) or any(v <= 0 for v in dwell):
        raise DesignFileError(
            f"{source}: `schedule.dwell_s` needs {len(order)} positive entries; {_FIX}"
        )
    rate = _number(doc, "firmware.control_rate_hz", source, positive=True)
    adc_channels = tuple(int(c) for c in _get(doc, "firmware.adc_channels", source))
    n_mass = n_x // 2
    if (
        len(adc_channels) != n_mass
        or sorted(adc_channels) != sorted(set(adc_channels))
        or any(not 0 <= c < 16 for c in adc_channels)
    ):
        raise DesignFileError(
            f"{source}: `firmware.adc_channels` must name {n_mass} distinct channels 0..15, "
            f"got {list(adc_channels)}; {_FIX}"
        )
    adc = AdcCalibration(
        zero_count=_number(doc, "firmware.adc.zero_count", source),
        metres_per_count=_number(doc, "firmware.adc.metres_per_count", source, positive=True),
        valid_min_count=int(_number(doc, "firmware.adc.valid_min_count", source)),
        valid_max_count=int(_number(doc, "firmware.adc.valid_max_count", source)),
        channels=adc_channels,
    )
    dist_model = _get(doc, "config.performance.disturbance_model", source)
    if dist_model not in ("actuator", "external"):
        raise DesignFileError(
            f"{source}: `config.performance.disturbance_model` is {dist_model!r}, "
            f"expected 'actuator' or 'external'; {_FIX}"
        )
    return SilDesign(
        source=source,
        raw=doc,
        design_hash=str(_get(doc, "hash", source)),
        A=A,
        Bu=Bu,
        Bd=Bd,
        C=C,
        D=D,
        n_mass=n_mass,
        Ts=1.0 / rate,
        control_rate_hz=int(rate),
        gammas=tuple(gammas),
        Ks=tuple(Ks),
        mus=tuple(mus),
        schedule_order=order,
        schedule_dwell_s=dwell,
        force_per_volt=_number(doc, "actuator.force_per_volt_N_per_V", source, positive=True),
        force_offset=_number(doc, "actuator.force_offset_N", source),
        supply_voltage=_number(doc, "actuator.supply_voltage_V", source, positive=True),
        max_force=_number(doc, "actuator.max_force_N", source, positive=True),
        compensate_offset=bool(_get(doc, "actuator.compensate_offset", source)),
        adc=adc,
        rho=_number(doc, "config.performance.rho", source, positive=True),
        disturbance_model=str(dist_model),
        disturbance_amplitude=_number(doc, "config.simulation.disturbance_amplitude_N", source),
        disturbance_omega=_number(doc, "config.simulation.disturbance_omega_rad_s", source),
        t_end_s=_number(doc, "config.simulation.t_end_s", source, positive=True),
        heartbeat_timeout_ms=int(_number(doc, "firmware.heartbeat_timeout_ms", source)),
        telemetry_decimation=int(
            _number(doc, "firmware.telemetry_decimation", source, positive=True)
        ),
        est_alpha=_number(doc, "estimator.alpha", source, positive=True),
        est_beta=_number(doc, "estimator.beta", source, positive=True),
        est_rate_hz=_number(doc, "estimator.rate_hz", source, positive=True),
    )


def load_design(path: str | Path) -> SilDesign:
    """Read and check a design.json file."""
    p = Path(path)
    if not p.is_file():
        raise DesignFileError(
            f"{p}: no such design file; give the path of a design.json written by "
            "`exo design --out DIR`, or no path to design the default first"
        )
    try:
        doc = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise DesignFileError(f"{p}: not valid JSON ({exc}); {_FIX}") from None
    return parse_design(doc, str(p))

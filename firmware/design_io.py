"""Read ``design.json`` defensively: every field the firmware needs, checked, with messages
that name the key, say what is wrong and how to fix it.

Only the keys the firmware uses are read; unknown keys are ignored, so the designer can add
fields without breaking codegen.  Contract: ``docs/design-json.md``.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from designer.exceptions import ExoUserError

__all__ = [
    "MAX_ESAS",
    "MAX_MASSES",
    "MAX_STATES",
    "SCHEMA_VERSION",
    "DesignError",
    "FirmwareDesign",
    "canonical_hash",
    "fits_one_board",
    "load_design",
    "parse_design",
]

SCHEMA_VERSION = 1
# What one ATmega2560 build holds (DESIGN.md budgets: 8 KB SRAM, 16 ADC channels)
MAX_STATES = 32
MAX_ESAS = 9


def fits_one_board(n_x: int, n_u: int) -> bool:
    """Whether one ATmega2560 build holds a network of n_x states and n_u ESAs."""
    return n_x <= MAX_STATES and n_u <= MAX_ESAS
MAX_MASSES = 16
_REDO = "re-run `exo design` to write a complete design.json"
_BROKEN = "the design is broken; re-run `exo design`"
_FIX = "fix the config and re-run `exo design`"
Array = NDArray[np.float64]


class DesignError(ExoUserError, ValueError):
    """design.json is missing a key, has a wrong shape or a non-finite value."""


def canonical_hash(doc: dict[str, Any]) -> str:
    """SHA-256 hex of the canonical JSON of ``doc`` without its ``hash`` key."""
    body = {k: v for k, v in doc.items() if k != "hash"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class FirmwareDesign:
    """What the firmware needs of a design, checked."""

    source: str
    hash_hex: str
    n_x: int
    n_u: int
    n_mass: int
    A: Array
    K: tuple[Array, ...]
    gamma: tuple[tuple[int, ...], ...]
    order: tuple[int, ...]
    dwell_s: tuple[float, ...]
    est_alpha: float
    est_beta: float
    est_rate_hz: float
    Ts: float
    Ad: Array | None
    Bud: Array | None
    force_per_volt: float
    force_offset: float
    supply_voltage: float
    max_force: float
    compensate_offset: bool
    firmware: dict[str, Any]
    adc: dict[str, Any]
    # the largest certified jump of one ESA's force at a switch (verification.switching.
    # force_jump_bound_N, N), None without a switching check (one period, fixture designs)
    switch_jump_N: float | None = None
    # how long the firmware spreads a switch's jump over (config periods.switch_transition_s)
    switch_transition_s: float = 0.01

    @property
    def n_periods(self) -> int:
        return len(self.K)


class _Reader:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, what: str, fix: str) -> DesignError:
        return DesignError(f"{self.source}: `{key}` {what}; {fix}")

    def obj(self, d: Any, key: str, path: str) -> dict[str, Any]:
        full = f"{path}.{key}" if path else key
        if not isinstance(d, dict) or key not in d:
            raise self.fail(full, "is missing", _REDO)
        v = d[key]
        if not isinstance(v, dict):
            raise self.fail(full, f"must be an object, got {type(v).__name__}",
                            "see docs/design-json.md")
        return v

    def num(self, d: dict[str, Any], key: str, path: str, *, positive: bool = False,
            default: float | None = None) -> float:
        full = f"{path}.{key}"
        if key not in d:
            if default is not None:
                return default
            raise self.fail(full, "is missing", _REDO)
        v = d[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(full, f"must be a number, got {v!r}", "see docs/design-json.md")
        if not math.isfinite(v):
            raise self.fail(full, f"is {v} (not finite)", _BROKEN)
        if positive and v <= 0:
            raise self.fail(full, f"must be > 0, got {v}", _FIX)
        return float(v)

    def integer(self, d: dict[str, Any], key: str, path: str, lo: int, hi: int,
                default: int | None = None) -> int:
        full = f"{path}.{key}"
        if key not in d:
            if default is not None:
                return default
            raise self.fail(full, "is missing", _REDO)
        v = d[key]
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(full, f"must be an integer, got {v!r}", "see docs/design-json.md")
        if not lo <= v <= hi:
            raise self.fail(full, f"is {v}, outside {lo}..{hi}", _FIX)
        return v

    def matrix(self, d: dict[str, Any], key: str, path: str, shape: tuple[int, int]) -> Array:
        full = f"{path}.{key}" if path else key
        if key not in d:
            raise self.fail(full, "is missing", _REDO)
        try:
            a = np.asarray(d[key], dtype=np.float64)
        except (TypeError, ValueError):
            raise self.fail(full, "is not a matrix of numbers (a list of equal-length rows)",
                            "see docs/design-json.md") from None
        if a.shape != shape:
            raise self.fail(full, f"has shape {a.shape}, expected {shape}",
                            "the design and its model disagree; re-run `exo design`")
        bad = np.argwhere(~np.isfinite(a))
        if bad.size:
            i, j = bad[0]
            raise self.fail(f"{full}[{i}][{j}]", f"is {a[i, j]} (not finite)",
                            _BROKEN)
        return a


def parse_design(doc: Any, source: str = "design.json", check_hash: bool = True) -> FirmwareDesign:
    """Check a parsed design.json and extract what the firmware needs."""
    r = _Reader(source)
    if not isinstance(doc, dict):
        raise DesignError(f"{source}: the top level must be a JSON object; is this a design.json?")
    sv = doc.get("schema_version")
    if sv != SCHEMA_VERSION:
        raise r.fail("schema_version", f"is {sv!r}, this firmware reads version {SCHEMA_VERSION}",
                     "re-run `exo design` with this version of exomuscle")
    h = doc.get("hash")
    if not isinstance(h, str) or len(h) != 64 or any(c not in "0123456789abcdef" for c in h):
        raise r.fail("hash", f"must be 64 lower-case hex digits, got {h!r}",
                     "re-run `exo design`; do not edit design.json by hand")
    if check_hash:
        actual = canonical_hash(doc)
        if actual != h:
            raise r.fail("hash", f"is {h[:16]}..., but the content hashes to {actual[:16]}...",
                         "the file was edited after `exo design` wrote it; re-run `exo design`")
    ver = doc.get("verification")
    if isinstance(ver, dict) and ver.get("passed") is False:
        raise r.fail("verification.passed", "is false: the designer's own verification failed",
                     "fix the design (see the verification section of design.json); the "
                     "firmware is generated only from verified designs")
    model = r.obj(doc, "model", "")
    n_x = r.integer(model, "n_x", "model", 2, MAX_STATES)
    n_u = r.integer(model, "n_u", "model", 1, MAX_ESAS)
    n_mass = r.integer(model, "n_mass", "model", 1, MAX_MASSES)
    if n_x != 2 * n_mass:
        raise r.fail("model.n_x", f"is {n_x} but n_mass is {n_mass}",
                     "the firmware needs x = [positions; velocities] with n_x = 2 n_mass")
    A = r.matrix(model, "A", "model", (n_x, n_x))
    periods = doc.get("periods")
    if not isinstance(periods, list) or not periods:
        raise r.fail("periods", "must be a non-empty list", "re-run `exo design`")
    if len(periods) > 32:
        raise r.fail("periods", f"has {len(periods)} entries, the firmware holds at most 32",
                     "use fewer periods ([periods] count)")
    Ks: list[Array] = []
    gammas: list[tuple[int, ...]] = []
    for j, p in enumerate(periods):
        path = f"periods[{j}]"
        if not isinstance(p, dict):
            raise r.fail(path, "must be an object", "see docs/design-json.md")
        Ks.append(r.matrix(p, "K", path, (n_u, n_x)))
        g = p.get("gamma")
        if (not isinstance(g, list) or len(g) != n_u
                or any(isinstance(x, bool) or x not in (0, 1) for x in g)):
            raise r.fail(f"{path}.gamma", f"must be a list of {n_u} zeros and ones, got {g!r}",
                         "re-run `exo design`")
        gammas.append(tuple(int(x) for x in g))
    sched = r.obj(doc, "schedule", "")
    order = sched.get("order")
    if (not isinstance(order, list) or not order or len(order) > 32
            or any(isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < len(Ks)
                   for i in order)):
        raise r.fail("schedule.order", f"must list 1..32 period indices in 0..{len(Ks) - 1}, "
                     f"got {order!r}", "re-run `exo design`")
    dwell = sched.get("dwell_s")
    if not isinstance(dwell, list) or len(dwell) != len(order):
        raise r.fail("schedule.dwell_s", f"must be a list of {len(order)} durations (one per "
                     "entry of schedule.order)", "re-run `exo design`")
    dw = tuple(r.num({"d": v}, "d", f"schedule.dwell_s[{i}]", positive=True)
               for i, v in enumerate(dwell))
    est = r.obj(doc, "estimator", "")
    kind = est.get("kind")
    if kind != "alpha_beta":
        raise r.fail("estimator.kind", f"is {kind!r}; the firmware runs only \"alpha_beta\"",
                     "set [firmware] estimator = \"alpha_beta\"")
    alpha = r.num(est, "alpha", "estimator")
    beta = r.num(est, "beta", "estimator")
    if not (0 < alpha < 2 and 0 < beta < 4 - 2 * alpha):
        raise r.fail("estimator", f"alpha = {alpha}, beta = {beta} give an unstable filter",
                     "need 0 < alpha < 2 and 0 < beta < 4 - 2 alpha")
    fw = r.obj(doc, "firmware", "")
    rate = r.integer(fw, "control_rate_hz", "firmware", 50, 2000)
    est_rate = r.num(est, "rate_hz", "estimator", positive=True)
    if abs(est_rate - rate) > 1e-9 * rate:
        raise r.fail("estimator.rate_hz", f"is {est_rate} but firmware.control_rate_hz is {rate}",
                     "the estimator runs at the control rate; re-run `exo design`")
    disc = doc.get("discrete") if isinstance(doc.get("discrete"), dict) else None
    Ad = Bud = None
    Ts = 1.0 / rate
    if disc is not None:
        Ts = r.num(disc, "Ts", "discrete", positive=True, default=Ts)
        if abs(Ts * rate - 1.0) > 1e-6:
            raise r.fail("discrete.Ts", f"is {Ts} but the control rate is {rate} Hz",
                         "re-run `exo design`")
        if "Ad" in disc and "Bud" in disc:
            Ad = r.matrix(disc, "Ad", "discrete", (n_x, n_x))
            Bud = r.matrix(disc, "Bud", "discrete", (n_x, n_u))
    act = r.obj(doc, "actuator", "")
    kf = r.num(act, "force_per_volt_N_per_V", "actuator", positive=True)
    off = r.num(act, "force_offset_N", "actuator")
    vs = r.num(act, "supply_voltage_V", "actuator", positive=True)
    fmax = r.num(act, "max_force_N", "actuator", positive=True,
                 default=kf * vs + min(off, 0.0))
    comp = act.get("compensate_offset", True)
    if not isinstance(comp, bool):
        raise r.fail("actuator.compensate_offset", f"must be true or false, got {comp!r}",
                     "see docs/design-json.md")
    adc = r.obj(fw, "adc", "firmware")
    for key in ("zero_count", "metres_per_count"):
        r.num(adc, key, "firmware.adc", positive=True)
    lo = r.integer(adc, "valid_min_count", "firmware.adc", 0, 1023)
    hi = r.integer(adc, "valid_max_count", "firmware.adc", 0, 1023)
    if not lo < adc["zero_count"] < hi:
        raise r.fail("firmware.adc", f"zero_count {adc['zero_count']} is not inside the valid "
                     f"window {lo}..{hi}", "fix [firmware.adc] in muscle.toml")
    jump: float | None = None
    sw = ver.get("switching") if isinstance(ver, dict) else None
    if isinstance(sw, dict) and "force_jump_bound_N" in sw:
        b = sw["force_jump_bound_N"]
        if not isinstance(b, list) or not b:
            raise r.fail("verification.switching.force_jump_bound_N",
                         f"must be a non-empty list of forces, got {b!r}", _REDO)
        jump = max(r.num({"b": v}, "b", f"verification.switching.force_jump_bound_N[{i}]")
                   for i, v in enumerate(b))
        if jump < 0:
            raise r.fail("verification.switching.force_jump_bound_N",
                         f"has a negative bound {jump}", _REDO)
    transition = 0.01
    cfg_periods = doc.get("config", {}).get("periods") if isinstance(doc.get("config"),
                                                                      dict) else None
    if isinstance(cfg_periods, dict) and "switch_transition_s" in cfg_periods:
        transition = r.num(cfg_periods, "switch_transition_s", "config.periods", positive=True)
    return FirmwareDesign(
        source=source, hash_hex=h, n_x=n_x, n_u=n_u, n_mass=n_mass, A=A, K=tuple(Ks),
        gamma=tuple(gammas), order=tuple(order), dwell_s=dw, est_alpha=alpha, est_beta=beta,
        est_rate_hz=est_rate, Ts=Ts, Ad=Ad, Bud=Bud, force_per_volt=kf, force_offset=off,
        supply_voltage=vs, max_force=fmax, compensate_offset=comp, firmware=fw, adc=adc,
        switch_jump_N=jump, switch_transition_s=transition,
    )


def load_design(path: str | Path, check_hash: bool = True) -> tuple[FirmwareDesign, dict[str, Any]]:
    """Read and check a design.json file; return the checked view and the raw document."""
    p = Path(path)
    if not p.is_file():
        raise DesignError(f"{p}: no such design file; run `exo design --out {p.parent}` first")
    try:
        doc = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise DesignError(f"{p}: not valid JSON ({exc}); re-run `exo design`") from None
    except UnicodeDecodeError:
        raise DesignError(f"{p}: not a text file; give the path of a design.json") from None
    return parse_design(doc, str(p), check_hash), doc

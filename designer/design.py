"""``run_design``: run the configured method, verify what it returns, and write the artefact.

The methods (A: all actuators, designer/alpha.py; B: SCA + slicing, designer/sca.py; C: branch
and bound, designer/bnb.py) each return a :class:`~designer.lmi.MethodResult`; several
periods (``periods.count > 1``) go to the rotation (designer/rotation.py).  Whatever they say,
every period's design is verified here (designer/verify.py) before anything is written, and
a design that fails is refused with :class:`~designer.exceptions.VerificationFailed`.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from designer.config import Config
from designer.estimator import AlphaBeta, alpha_beta_gains
from designer.exceptions import ConfigError, InfeasibleDesign
from designer.export import (
    PeriodRecord,
    build_design_document,
    design_json_text,
    write_mat,
    write_output_dir,
)
from designer.model import Model, build_model
from designer.report import (
    FIGURES,
    plot_curve,
    plot_estimator_sweep,
    plot_traces,
    render_report,
)
from designer.verify import PeriodVerification, require_passed, verify_period

__all__ = ["METHODS", "DesignRun", "PeriodDesign", "run_design", "summary", "write_design"]

Progress = Callable[[str], None]

# method letter -> (module, function); imported when used so each method stays optional
METHODS: dict[str, tuple[str, str]] = {
    "A": ("designer.alpha", "method_a"),
    "B": ("designer.sca", "method_b"),
    "C": ("designer.bnb", "method_c"),
}


@dataclass(frozen=True)
class PeriodDesign:
    """One period's synthesis and the bounds the method proved for it."""

    synthesis: Any
    lower: float
    upper: float
    gap: float


@dataclass
class DesignRun:
    """A verified design, ready to be written.

    Attributes
    ----------
    cfg : Config
        The effective config (command-line overrides applied).
    config_text : str
        The TOML text as read.
    model : Model
    method : str
    periods : list of PeriodDesign
        One per period j = 0..T-1.
    order, dwell_s : list
        The cyclic schedule: period indices and how long each runs.
    verification : list of PeriodVerification
        The checks of every period's loop.
    estimator : AlphaBeta
    records : list of dict
        Solver records of every stage.
    curve : list of (float, float)
        The method's curve (mu(alpha) for A and B; best mu per k for C).
    details : dict
        Method-specific evidence (for a rotation: the schedule's bounds and the switching
        check).
    overrides : dict
        What the command line changed relative to the file.
    wall_s : float
        Wall time of design and verification.
    doc : dict
        The design.json document (hash included).
    """

    cfg: Config
    config_text: str
    model: Model
    method: str
    periods: list[PeriodDesign]
    order: list[int]
    dwell_s: list[float]
    verification: list[PeriodVerification]
    estimator: AlphaBeta
    records: list[dict[str, Any]]
    curve: list[tuple[float, float]]
    details: dict[str, Any]
    overrides: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    doc: dict[str, Any] = field(default_factory=dict)


def _gamma(syn: Any) -> list[int]:
    return [int(v) for v in np.asarray(syn.inputs, dtype=bool)]


def _call_method(
    method: str, model: Model, cfg: Config, progress: Progress | None, time_limit: float | None
) -> Any:
    module, name = METHODS[method]
    fn = getattr(importlib.import_module(module), name)
    if method == "C":
        return fn(model, cfg, progress=progress, time_limit=time_limit)
    return fn(model, cfg, progress=progress)


def _single_period(
    method: str, model: Model, cfg: Config, progress: Progress | None, time_limit: float | None
) -> tuple[list[PeriodDesign], list[int], list[float], list[Any], list[Any], dict[str, Any]]:
    result = _call_method(method, model, cfg, progress, time_limit)
    syn = result.synthesis
    if not syn.certified or not math.isfinite(syn.mu):
        why = getattr(syn, "reason", "") or "no certified point"
        raise InfeasibleDesign(
            f"method {method}: no certified design at alpha = {syn.alpha} ({why}); lower "
            "design.alpha, widen [design] alpha_min..alpha_max, or allow more ESAs"
        )
    period = PeriodDesign(syn, float(result.lower), float(result.upper), float(result.gap))
    curve = [tuple(map(float, c)) for c in result.curve]
    return ([period], [0], [cfg.periods.length_s], list(result.records), curve,
            dict(result.details))


def _rotation(
    model: Model, cfg: Config, progress: Progress | None, time_limit: float | None
) -> tuple[list[PeriodDesign], list[int], list[float], list[Any], list[Any], dict[str, Any]]:
    from designer.rotation import design_rotation

    rot = design_rotation(model, cfg, progress=progress, time_limit=time_limit)
    # each period's selection is fixed, and its SDP at fixed alpha is exact: its mu is both
    # bounds; what the search proved about the schedule as a whole is in ``rotation``
    periods = [PeriodDesign(s, float(s.mu), float(s.mu), 0.0) for s in rot.syntheses]
    details: dict[str, Any] = {
        "rotation": {
            "cost": rot.cost, "lower": rot.lower, "gap": rot.gap, "proven": rot.proven,
            "sdps": rot.sdps, "wall_s": rot.wall_s, "temperatures_C": rot.temperatures_C,
            "heat_W": rot.heat_W, "log": rot.log,
            "schedule": [_active(s) for s in rot.syntheses],
            "dwell_s": [float(v) for v in rot.dwell_s],
        },
        "switching": rot.switching.as_dict(),
    }
    if cfg.periods.damaged:
        details["damage"] = _rotation_damage(model, cfg, rot, progress, time_limit)
    return (periods, list(rot.order), [float(v) for v in rot.dwell_s],
            [s.record for s in rot.syntheses], [], details)


def _active(syn: Any) -> list[int]:
    return [i + 1 for i, g in enumerate(_gamma(syn)) if g]


def _rotation_damage(
    model: Model, cfg: Config, rot: Any, progress: Progress | None, time_limit: float | None
) -> dict[str, Any]:
    """What the damaged ESAs cost a rotation: the same rotation with every ESA available.

    The intact search starts from every SDP the damaged one solved (an SDP's value does not
    depend on which ESAs may be used), so it solves only those that involve damaged ESAs.
    """
    from designer.rotation import design_rotation

    raw = cfg.model_dump()
    raw["periods"]["damaged"] = []
    intact_cfg = Config.model_validate(raw)
    damaged = list(cfg.periods.damaged)
    out: dict[str, Any] = {
        "damaged": damaged, "cost": rot.cost, "mu": [float(s.mu) for s in rot.syntheses],
        "schedule": [_active(s) for s in rot.syntheses],
    }
    if progress is not None:
        progress(f"ESAs {damaged} damaged: designing the intact rotation to compare with")
    try:
        intact = design_rotation(model, intact_cfg, time_limit=time_limit,
                                 known=rot.evaluations)
    except InfeasibleDesign as exc:
        return {**out, "cost_undamaged": None, "loss_percent": None,
                "undamaged_error": str(exc)}
    out.update({
        "cost_undamaged": intact.cost,
        "mu_undamaged": [float(s.mu) for s in intact.syntheses],
        "schedule_undamaged": [_active(s) for s in intact.syntheses],
        "loss_percent": 100.0 * (rot.cost - intact.cost) / intact.cost,
        "proven": bool(rot.proven and intact.proven),
        "sdps_undamaged": intact.sdps,
        "wall_s_undamaged": intact.wall_s,
    })
    if progress is not None:
        progress(f"ESAs {damaged} damaged: rotation cost {intact.cost:.6g} with every ESA "
                 f"available -> {rot.cost:.6g} ({out['loss_percent']:+.2f} %); mu per period "
                 f"{_fmt_list(out['mu_undamaged'])} -> {_fmt_list(out['mu'])}; schedule "
                 f"{out['schedule_undamaged']} -> {out['schedule']}")
    return out


def _fmt_list(values: list[float]) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in values) + "]"


def run_design(
    cfg: Config,
    config_text: str,
    *,
    method: str | None = None,
    progress: Progress | None = None,
    time_limit: float | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> DesignRun:
    """Design, certify and verify; raise rather than return a design that does not hold.

    One period (``periods.count = 1``) runs the configured method; several run the
    multi-period rotation (designer/rotation.py), whose selections come from method C's
    search.  Every period's design is then verified on its own (designer/verify.py).

    Parameters
    ----------
    cfg : Config
        Validated config; ``cfg.design.method`` unless ``method`` is given.
    config_text : str
        The TOML as read, kept in design.json.
    method : {"A", "B", "C"}, optional
    progress : callable(str), optional
        Receives one line per step of long work (alpha search, B&B nodes).
    time_limit : float, optional
        Seconds for the branch-and-bound searches (method C, the rotation).
    overrides : mapping, optional
        Recorded in design.json (what the command line changed).

    Raises
    ------
    InfeasibleDesign
        The method found no certified design (with what to change).
    VerificationFailed
        A period failed verification (each reason listed).
    """
    method = method or cfg.design.method
    if method not in METHODS:
        raise ConfigError(f"--method {method!r}: choose one of {', '.join(METHODS)}")
    t0 = time.perf_counter()
    est = alpha_beta_gains(cfg.firmware.estimator_bandwidth_hz, cfg.firmware.control_rate_hz)
    model = build_model(cfg)
    if cfg.periods.count == 1:
        parts = _single_period(method, model, cfg, progress, time_limit)
    else:
        if method != "C":
            raise ConfigError(
                f"periods.count = {cfg.periods.count} with method {method}: a rotation of "
                "several periods is designed by the branch and bound; use --method C or "
                "periods.count = 1"
            )
        parts = _rotation(model, cfg, progress, time_limit)
    periods, order, dwell, records, curve, details = parts
    run = DesignRun(
        cfg=cfg, config_text=config_text, model=model, method=method, periods=periods,
        order=order, dwell_s=dwell, verification=[], estimator=est,
        records=[dataclasses.asdict(r) for r in records], curve=curve, details=details,
        overrides=dict(overrides or {}),
    )
    k_fw, gain_bits, fw_note = _firmware_gains(run)
    # B and C select the ESAs to meet target_mu2 (a rotation weighs them instead)
    target_mu2 = (cfg.design.target_mu2 if method in ("B", "C") and cfg.periods.count == 1
                  else None)
    if progress is not None:
        progress(f"verifying {len(periods)} period(s): certificate, continuous simulation, "
                 f"sampled loop at {cfg.firmware.control_rate_hz} Hz with {fw_note}")
    run.verification = [
        verify_period(
            model, cfg, np.asarray(_gamma(p.synthesis)), p.synthesis.P, p.synthesis.K,
            p.synthesis.alpha, mu0_claim=p.synthesis.mu0, mu1_claim=p.synthesis.mu1,
            K_firmware=None if k_fw is None else k_fw[j], gain_bits=gain_bits,
            target_mu2=target_mu2,
        )
        for j, p in enumerate(periods)
    ]
    require_passed(run.verification)
    if progress is not None:
        for j, v in enumerate(run.verification):
            progress(_board_line(j, v, cfg.firmware.estimator_bandwidth_hz))
    run.details = {**run.details, "firmware_gains": fw_note}
    run.wall_s = time.perf_counter() - t0
    run.doc = _document(run)
    return run


def _board_line(j: int, v: PeriodVerification, bandwidth_hz: float) -> str:
    """What the loop the board runs guarantees, for the progress output."""
    s = v.sampled
    delay = (f", {1e3 * s.loop_delay_s:.2f} ms delay" if np.isfinite(s.loop_delay_s) else "")
    parts = []
    if s.board is not None:
        parts.append(f"certified mu {s.board.mu_board:.4g} "
                     f"({s.board.mu_board / v.certificate.mu:.3g}x the design's)")
    if s.noise is not None:
        parts.append(f"sensor-noise force {100 * s.noise.max_force_rms_fraction:.2g} % of the "
                     "range RMS")
    return (f"period {j}, the board's loop ({bandwidth_hz:g} Hz estimator{delay}): "
            + "; ".join(parts) + " (report.md: the estimator bandwidth's trade-off)")


# F_CPU of the Arduino Mega 2560; only the PWM tables depend on it, not the gains
_F_CPU_HZ = 16_000_000


def _firmware_gains(run: DesignRun) -> tuple[list[Any] | None, int, str]:
    """The gains the firmware will store, so that they are certified and the sampled loop is
    verified with them.

    With ``number_format = "fixed"`` the firmware's own quantiser (firmware/quantise.py)
    is run on the design as it will be written, in the gain word it chooses
    (``[firmware] gain_bits``), and its tables are read back in SI units; with ``float`` the
    firmware stores the designer's gains.  Returns the gains (None: the designer's own), the
    gain word and a note for the record.
    """
    if run.cfg.firmware.number_format != "fixed":
        return None, 16, "float gains (the designer's K)"
    from firmware.design_io import MAX_ESAS, MAX_STATES, fits_one_board, parse_design
    from firmware.quantise import quantise

    if not fits_one_board(run.model.n_x, run.model.n_u):
        # a network larger than one board holds is still designed and recorded; it only
        # cannot be flashed, and `exo codegen` says so
        return None, 16, (f"the designer's gains: {run.model.n_x} states and {run.model.n_u} ESAs "
                      f"exceed one ATmega2560 build ({MAX_STATES} states, {MAX_ESAS} ESAs), "
                      "so no firmware tables exist for this design")

    doc = _document(run, verified=False)
    fd = parse_design(doc, "design.json (being written)", check_hash=False)
    pwm_top = round(_F_CPU_HZ / run.cfg.firmware.pwm_frequency_hz) - 1
    fmt = quantise(fd, pwm_top)
    gains = [fmt.K_from_int(j) for j in range(len(run.periods))]
    err = max(fmt.K_rel_error)
    word = "int16" if fmt.gain_bits == 16 else f"int8 (velocities x 2^{fmt.K_vel_shift})"
    return gains, fmt.gain_bits, (f"the firmware's {word} gains (max relative error {err:.2e}; "
                                  f"{fmt.gain_bits_reason})")


def _document(run: DesignRun, verified: bool = True) -> dict[str, Any]:
    """design.json for ``run``; ``verified=False`` gives the document before verification
    (an empty ``verification``), which the firmware's quantiser reads."""
    records = []
    for j, p in enumerate(run.periods):
        syn = p.synthesis
        cert = run.verification[j].certificate if verified else syn
        records.append(PeriodRecord(
            gamma=_gamma(syn),
            K=np.asarray(syn.K),
            P=np.asarray(syn.P),
            alpha=float(syn.alpha),
            mu=cert.mu,
            mu0=cert.mu0,
            mu1=cert.mu1,
            bounds={"lower": p.lower, "upper": p.upper, "gap": p.gap},
            lmi_max_eig=dict(cert.lmi_max_eig),
        ))
    if not verified:
        return build_design_document(
            cfg=run.cfg, config_text=run.config_text, model=run.model, method=run.method,
            periods=records, order=run.order, dwell_s=run.dwell_s, estimator=run.estimator,
            verification={}, solver_records=run.records, curve=run.curve, details={},
            overrides=run.overrides,
        )
    # top level: period 0's checks (the documented keys) and the verdict over every period
    vj = run.verification[0].to_json()
    vj["u_bound"] = run.verification[0].certificate.u_bound
    vj["periods"] = [
        {**v.to_json(), "u_bound": v.certificate.u_bound} for v in run.verification
    ]
    vj["sampled"]["gains"] = run.details.get("firmware_gains")
    vj["passed"] = all(v.passed for v in run.verification)
    vj["reasons"] = [r for v in run.verification for r in v.reasons]
    if "switching" in run.details:
        vj["switching"] = run.details["switching"]
    return build_design_document(
        cfg=run.cfg,
        config_text=run.config_text,
        model=run.model,
        method=run.method,
        periods=records,
        order=run.order,
        dwell_s=run.dwell_s,
        estimator=run.estimator,
        verification=vj,
        solver_records=run.records,
        curve=run.curve,
        details=run.details,
        overrides=run.overrides,
    )


def write_design(run: DesignRun, out_dir: Path) -> Path:
    """Write design.json, report.md, design.mat and the figures, all or nothing."""
    doc = run.doc
    ver = run.verification[0]
    figures: list[str] = []

    def figs(path: Path) -> None:
        figures.extend(
            plot_traces(
                path.parent,
                ver.continuous.trace,
                ver.sampled_traces,
                bound_p=ver.continuous.bound_p,
                force_limit=ver.sampled.force_limit_N,
                title=f"method {run.method}",
            )
        )
        if doc.get("curve"):
            plot_curve(path.parent / FIGURES["curve"], doc["curve"], run.method)
            figures.append(FIGURES["curve"])
        sweep = doc["verification"]["sampled"].get("estimator_sweep")
        if sweep:
            plot_estimator_sweep(path.parent / FIGURES["estimator"], sweep,
                                 run.cfg.firmware.estimator_bandwidth_hz,
                                 doc["periods"][0]["mu"])
            figures.append(FIGURES["estimator"])

    writers = {
        "design.json": lambda p: p.write_text(design_json_text(doc)),
        "design.mat": lambda p: write_mat(p, doc),
        FIGURES["norms"]: figs,  # writes every figure beside it
        "report.md": lambda p: p.write_text(render_report(doc, figures)),
    }
    return write_output_dir(out_dir, writers)


def summary(run: DesignRun, out_dir: Path | None) -> dict[str, Any]:
    """The ``--json`` summary: what was designed, where it went, and whether it verified."""
    p0 = run.doc["periods"][0]
    smp = run.doc["verification"]["sampled"]
    periods = [
        {"gamma": p["gamma"], "active_esas": [i + 1 for i, g in enumerate(p["gamma"]) if g],
         "mu": p["mu"], "alpha": p["alpha"]}
        for p in run.doc["periods"]
    ]
    return {
        "periods": periods,
        "schedule": run.doc["schedule"],
        "out_dir": None if out_dir is None else str(out_dir),
        "hash": run.doc["hash"],
        "method": run.method,
        "gamma": p0["gamma"],
        "active_esas": [i + 1 for i, g in enumerate(p0["gamma"]) if g],
        "alpha": p0["alpha"],
        "mu": p0["mu"],
        "mu2": p0["mu"] ** 2,
        "bounds": p0["bounds"],
        "verification_passed": run.doc["verification"]["passed"],
        "sampled_spectral_radius": smp["spectral_radius"],
        "mu_sampled": smp["mu_sampled"],
        # the certificate of the gains the firmware runs (quantised), None for float gains
        "firmware_gains": run.doc["verification"].get("firmware_gains"),
        # the best certificate of the gains that run over alpha (verify.best_alpha_certificate)
        "best_alpha": run.doc["verification"].get("best_alpha"),
        "solver_wall_s": sum(r.get("wall_s") or 0.0 for r in run.doc["solver"]),
        "wall_s": run.wall_s,
        **_rotation_summary(run.doc["method_details"]),
    }


def _rotation_summary(details: Mapping[str, Any]) -> dict[str, Any]:
    """A rotation's proven bounds on the schedule's cost, and what damage cost it."""
    out: dict[str, Any] = {}
    rot = details.get("rotation")
    if rot is not None:
        out["rotation"] = {k: rot[k] for k in ("cost", "lower", "gap", "proven", "sdps",
                                               "schedule", "dwell_s")}
    if "damage" in details:
        out["damage"] = details["damage"]
    return out

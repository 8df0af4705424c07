"""``run_design``: run the configured method, verify what it returns, and write the artefact.

The methods (A: all actuators, designer/lmi.py; B: SCA + slicing, designer/sca.py; C: branch
and bound, designer/bnb.py) each return a :class:`~designer.lmi.MethodResult`.  Whatever they
say, the design is verified here (designer/verify.py) before anything is written, and a
design that fails is refused with :class:`~designer.exceptions.VerificationFailed`.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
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
from designer.report import FIGURES, plot_curve, plot_traces, render_report
from designer.verify import PeriodVerification, require_passed, verify_period

__all__ = ["METHODS", "DesignRun", "run_design", "summary", "write_design"]

Progress = Callable[[str], None]

# method letter -> (module, function); imported when used so each method stays optional
METHODS: dict[str, tuple[str, str]] = {
    "A": ("designer.lmi", "method_a"),
    "B": ("designer.sca", "method_b"),
    "C": ("designer.bnb", "method_c"),
}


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
    result : MethodResult
        What the method returned (see designer/lmi.py).
    verification : PeriodVerification
        The checks of period 0 (the only period designed so far).
    estimator : AlphaBeta
    overrides : dict
        What the command line changed relative to the file.
    doc : dict
        The design.json document (hash included).
    """

    cfg: Config
    config_text: str
    model: Model
    method: str
    result: Any
    verification: PeriodVerification
    estimator: AlphaBeta
    overrides: dict[str, Any] = field(default_factory=dict)
    doc: dict[str, Any] = field(default_factory=dict)

    @property
    def gamma(self) -> list[int]:
        return [int(v) for v in np.asarray(self.result.synthesis.inputs, dtype=bool)]


def _call_method(
    method: str, model: Model, cfg: Config, progress: Progress | None, time_limit: float | None
) -> Any:
    module, name = METHODS[method]
    fn = getattr(importlib.import_module(module), name)
    if method == "C":
        return fn(model, cfg, progress=progress, time_limit=time_limit)
    return fn(model, cfg, progress=progress)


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
        Seconds for method C's search.
    overrides : mapping, optional
        Recorded in design.json (what the command line changed).

    Raises
    ------
    InfeasibleDesign
        The method found no certified design (with what to change).
    VerificationFailed
        The design failed verification (each reason listed).
    """
    method = method or cfg.design.method
    if method not in METHODS:
        raise ConfigError(f"--method {method!r}: choose one of {', '.join(METHODS)}")
    if cfg.periods.count != 1:
        raise ConfigError(
            f"periods.count = {cfg.periods.count}: only single-period designs are supported so "
            "far (one gain set, schedule order [0]); set periods.count = 1"
        )
    est = alpha_beta_gains(cfg.firmware.estimator_bandwidth_hz, cfg.firmware.control_rate_hz)
    model = build_model(cfg)
    result = _call_method(method, model, cfg, progress, time_limit)
    syn = result.synthesis
    if not syn.certified or not math.isfinite(syn.mu):
        why = getattr(syn, "reason", "") or "no certified point"
        raise InfeasibleDesign(
            f"method {method}: no certified design at alpha = {syn.alpha} ({why}); lower "
            "design.alpha, widen [design] alpha_min..alpha_max, or allow more ESAs"
        )
    if progress is not None:
        progress(f"verifying: certificate, continuous simulation, sampled loop at "
                 f"{cfg.firmware.control_rate_hz} Hz")
    ver = verify_period(
        model, cfg, syn.inputs.astype(int), syn.P, syn.K, syn.alpha,
        mu0_claim=syn.mu0, mu1_claim=syn.mu1,
    )
    require_passed([ver])
    run = DesignRun(
        cfg=cfg, config_text=config_text, model=model, method=method, result=result,
        verification=ver, estimator=est, overrides=dict(overrides or {}),
    )
    run.doc = _document(run)
    return run


def _document(run: DesignRun) -> dict[str, Any]:
    res, ver = run.result, run.verification
    syn, cert = res.synthesis, ver.certificate
    period = PeriodRecord(
        gamma=run.gamma,
        K=np.asarray(syn.K),
        P=np.asarray(syn.P),
        alpha=float(syn.alpha),
        mu=cert.mu,
        mu0=cert.mu0,
        mu1=cert.mu1,
        bounds={"lower": float(res.lower), "upper": float(res.upper), "gap": float(res.gap)},
        lmi_max_eig=dict(cert.lmi_max_eig),
    )
    vj = ver.to_json()
    vj["periods"] = [ver.to_json()]
    vj["u_bound"] = cert.u_bound
    records = [dataclasses.asdict(r) for r in res.records]
    return build_design_document(
        cfg=run.cfg,
        config_text=run.config_text,
        model=run.model,
        method=run.method,
        periods=[period],
        estimator=run.estimator,
        verification=vj,
        solver_records=records,
        curve=[tuple(map(float, c)) for c in res.curve],
        details=res.details,
        overrides=run.overrides,
    )


def write_design(run: DesignRun, out_dir: Path) -> Path:
    """Write design.json, report.md, design.mat and the figures, all or nothing."""
    doc = run.doc
    ver = run.verification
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
    return {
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
        "wall_s": sum(r.get("wall_s") or 0.0 for r in run.doc["solver"]),
    }

"""The human-readable side of a design: ``report.md`` and the figures beside it.

The figures follow the paper's Fig. 5-7 (norms of x, p and d over time; ||u(t)||; x1(t)),
with the firmware's sampled loop drawn over the continuous one, plus the method's curve
(mu(alpha) for methods A and B, the best mu per number of ESAs for method C).  Everything
is read from the design document and the simulated traces, so the report cannot disagree
with design.json.  Figures are drawn with matplotlib's object API (``Figure``, rendered by the
Agg canvas), so no GUI backend or global pyplot state is involved.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from designer.sampled import SampledTrace
from designer.simulate import Trace

__all__ = ["PAPER_TABLE_I", "plot_curve", "plot_traces", "render_report"]

# The paper's Table I: scenario -> (alpha, mu, sum Gamma, Delta t [s], Gamma)
PAPER_TABLE_I: dict[str, tuple[float, float, int, float, tuple[int, ...]]] = {
    "A": (0.169, 0.44, 8, 58.3, (1, 1, 1, 1, 1, 1, 1, 1)),
    "B": (0.104, 0.62, 3, 189.9, (0, 0, 0, 0, 1, 0, 1, 1)),
    "C": (0.100, 0.63, 2, 74.4, (0, 0, 0, 1, 0, 0, 0, 1)),
}

FIGURES = {
    "norms": "fig_norms.png",
    "u": "fig_u.png",
    "x1": "fig_x1.png",
    "curve": "fig_curve.png",
    "estimator": "fig_estimator.png",
}


def _finite(v: Any) -> float:
    """A recorded number, NaN where the record holds none (JSON's null: inf or undefined)."""
    return float(v) if v is not None and math.isfinite(v) else math.nan


def _board_rows(board: Mapping[str, Any] | None, mu: float) -> list[list[Any]]:
    """The certified bound of the board's loop (designer/board_certificate.py)."""
    if board is None:
        return []
    where = (f"{1e3 * board['delay_s']:.2f} ms delay" if board["delay_s"] > 0
             else "no delay model")
    return [[f"certified mu of the board's loop (sampled, estimated, the gains it runs, {where}; "
             "linear): every instant / the ticks / against the design's mu",
             f"{_fmt(board['mu_board'])} / {_fmt(board['mu_ticks'])} / "
             f"{board['mu_board'] / mu:.3g}x"]]


def _noise_rows(noise: Mapping[str, Any] | None, adc: Mapping[str, Any]) -> list[list[Any]]:
    """The sensors' noise through the loop (designer/noise.py), informative."""
    if noise is None:
        return []
    where = (f"with the {1e3 * noise['delay_s']:.2f} ms delay" if noise["delay_s"] > 0
             else "without delay")
    return [
        [f"sensor noise {adc['noise_counts_rms']:g} counts RMS ({_fmt(noise['sensor_rms_m'])} m) "
         f"-> largest force noise, RMS [N] ({where})",
         f"{_fmt(noise['max_force_rms_N'])} ({100 * noise['max_force_rms_fraction']:.2g} % of "
         "the force range)"],
        ["-> largest velocity-estimate noise, RMS [m/s]",
         _fmt(noise["max_velocity_estimate_rms_m_s"])],
        ["-> largest mass position noise, RMS [m]", _fmt(noise["max_position_rms_m"])],
    ]


def _sweep_lines(sweep: Sequence[Mapping[str, Any]] | None, configured_hz: float
                 ) -> list[str]:
    """The estimator bandwidth's trade-off (designer/estimator_choice.py), informative."""
    if not sweep:
        return []

    def noise(p: Mapping[str, Any]) -> str:
        f = _finite(p["max_force_rms_fraction"])
        return "unstable" if math.isnan(f) else f"{100 * f:.3g} %"

    rows = [[f"{p['bandwidth_hz']:g}" + (" (configured)" if p["bandwidth_hz"] == configured_hz
                                          else ""),
             _fmt(p["spectral_radius"], 6), _fmt(p["spectral_radius_delayed"], 6),
             _fmt(p.get("mu_board")), noise(p)]
            for p in sweep]
    return [
        f"The estimator bandwidth's trade-off for these gains (configured {configured_hz:g} "
        "Hz): a slower filter lags, which costs the board's loop performance and, with its "
        "delay, stability; a faster one passes more of the sensors' noise to the forces:",
        "",
        _table(["bandwidth [Hz]", "spectral radius", "with the delay",
                "certified mu of the board's loop", "largest force noise RMS (of the range)"],
               rows),
        "",
        *_bandwidth_hint(sweep, configured_hz),
    ]


# a bandwidth is suggested only if its force noise stays within this factor of the configured
# one's: the noise figure is the quantisation's unless the lab entered its sensors' own
NOISE_HEADROOM = 1.5


def _bandwidth_hint(sweep: Sequence[Mapping[str, Any]], configured_hz: float) -> list[str]:
    """The swept bandwidth with the best certified board performance at comparable noise."""
    def stable(p: Mapping[str, Any]) -> bool:
        return not (math.isnan(_finite(p.get("mu_board")))
                    or math.isnan(_finite(p["max_force_rms_fraction"])))

    (here,) = [p for p in sweep if p["bandwidth_hz"] == configured_hz] or [None]
    if here is None or not stable(here):
        return []
    ok = [p for p in sweep if stable(p)
          and p["max_force_rms_fraction"] <= NOISE_HEADROOM * here["max_force_rms_fraction"]]
    best = min(ok, key=lambda p: p["mu_board"])
    if best["bandwidth_hz"] == configured_hz:
        return [f"At the configured {configured_hz:g} Hz the board's certified mu is the best "
                f"of the bandwidths whose force noise is within {NOISE_HEADROOM:g}x its own.",
                ""]
    return [f"**Hint:** at {best['bandwidth_hz']:g} Hz the board's certified mu is "
            f"{_fmt(best['mu_board'])} instead of {_fmt(here['mu_board'])} "
            f"({best['mu_board'] / here['mu_board']:.2f}x), for a force noise of "
            f"{100 * best['max_force_rms_fraction']:.3g} % of the range RMS instead of "
            f"{100 * here['max_force_rms_fraction']:.3g} % (the best within "
            f"{NOISE_HEADROOM:g}x the configured noise): if the sensors are as quiet as "
            "`[firmware.adc] noise_counts_rms` says, raise `firmware.estimator_bandwidth_hz`.",
            ""]


def _firmware_certificate_rows(ver: Mapping[str, Any]) -> list[list[Any]]:
    """The quantised gains' own certificate, and the best over alpha of the gains that run,
    a row each per period."""
    per = ver.get("periods") or [ver]
    rows = []
    for j, v in enumerate(per):
        fg = v.get("firmware_gains")
        if fg is not None:
            rows.append([f"period {j}: certificate of the firmware's {fg['gain_bits']}-bit "
                         "gains at the design's alpha: mu, ||u|| bound [N]",
                         f"{_fmt(fg['mu'])}, {_fmt(fg['u_bound'])}"
                         + ("" if fg["certified"] else " (NOT certified)")])
        ba = v.get("best_alpha")
        if ba is not None:
            rows.append([f"period {j}: the best certificate of the {ba['gains']} gains over "
                         "alpha (their Lyapunov matrix): mu, alpha, ||u|| bound [N]",
                         f"{_fmt(ba['mu'])}, {_fmt(ba['alpha'])}, {_fmt(ba['u_bound'])}"])
    return rows


def _fmt(v: Any, digits: int = 4) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.{digits}g}"
    return str(v)


def _cell(v: Any) -> str:
    return _fmt(v).replace("|", "\\|")  # a bare | would end the Markdown cell


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(_cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_cell(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def plot_traces(
    directory: Path,
    cont: Trace,
    sampled: Mapping[str, SampledTrace],
    *,
    bound_p: float,
    force_limit: float,
    title: str,
) -> list[str]:
    """Write Fig. 5-7 analogues into ``directory``; returns the file names written."""
    written = []
    fig = Figure(figsize=(7, 4))
    ax = fig.subplots()
    ax.plot(cont.t, cont.norm("x"), label="||x(t)||")
    ax.plot(cont.t, cont.norm("p"), label="||p(t)||")
    ax.plot(cont.t, cont.norm("d"), label="||d(t)||", alpha=0.7)
    if "linear" in sampled:
        s = sampled["linear"]
        ax.plot(s.t, s.norm("p"), "--", label="||p|| sampled loop")
    ax.axhline(bound_p, color="k", lw=0.8, ls=":", label="mu rho (certified bound)")
    ax.set_xlabel("t [s]")
    ax.set_title(f"{title}: norms of x, p and d (cf. paper Fig. 5)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(directory / FIGURES["norms"], dpi=110)
    written.append(FIGURES["norms"])

    def two_panels(key: str, signal: str, ylabel: str, heading: str) -> None:
        # top: the linear loops (continuous and sampled); bottom: the saturated firmware
        # loop, on its own scale so that it cannot hide the linear response
        fig = Figure(figsize=(7, 6))
        top, bottom = fig.subplots(2, 1, sharex=True)

        def values(tr: Trace | SampledTrace) -> Any:
            return tr.norm("u") if signal == "u" else tr.x[:, 0]

        top.plot(cont.t, values(cont), label="continuous")
        if "linear" in sampled:
            top.plot(sampled["linear"].t, values(sampled["linear"]), "--", label="sampled loop")
        top.set_ylabel(ylabel)
        top.set_title(f"{title}: {heading}")
        top.legend(fontsize=8)
        top.grid(alpha=0.3)
        if "saturated" in sampled:
            sat = sampled["saturated"]
            bottom.plot(sat.t, values(sat), color="C2",
                        label=f"sampled loop, per-ESA force limit {force_limit:.3g} N")
            bottom.legend(fontsize=8)
        bottom.set_ylabel(ylabel)
        bottom.set_xlabel("t [s]")
        bottom.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(directory / FIGURES[key], dpi=110)
        written.append(FIGURES[key])

    two_panels("u", "u", "||u|| [N]", "input norm ||u(t)|| (cf. paper Fig. 6)")
    two_panels("x1", "x1", "x1 [m]", "first state x1(t) (cf. paper Fig. 7)")
    return written


def plot_estimator_sweep(path: Path, sweep: Sequence[Mapping[str, Any]],
                         configured_hz: float, mu: float) -> None:
    """The board's certified performance and force noise against the estimator bandwidth."""
    bw = [p["bandwidth_hz"] for p in sweep]
    fig = Figure(figsize=(7, 6))
    top, bottom = fig.subplots(2, 1, sharex=True)

    top.plot(bw, [_finite(p.get("mu_board")) for p in sweep], "o-",
             label="certified mu of the board's loop")
    top.axhline(mu, color="k", lw=0.8, ls=":", label=f"the design's mu = {mu:.4g}")
    top.set_ylabel("mu (||p|| / rho)")
    top.set_title("the estimator bandwidth: the board's performance against force noise")
    top.legend(fontsize=8)
    top.grid(alpha=0.3)
    noise = [100 * _finite(p["max_force_rms_fraction"]) for p in sweep]
    bottom.plot(bw, noise, "o-", color="C2")
    bottom.set_ylabel("largest force noise, RMS [% of range]")
    bottom.set_xlabel("firmware.estimator_bandwidth_hz [Hz] (unstable points omitted)")
    shown = [n for n in noise if math.isfinite(n) and n > 0]
    if shown and max(shown) > 20 * min(shown):  # near the stability edge noise soars
        bottom.set_yscale("log")
    bottom.grid(alpha=0.3)
    for ax in (top, bottom):
        ax.axvline(configured_hz, color="C3", lw=1, label="configured")
    bottom.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def plot_curve(path: Path, curve: Sequence[Sequence[float]], method: str) -> None:
    """The method's curve: mu(alpha) (A, B) or the best mu per number of ESAs (C)."""
    xs = [c[0] for c in curve]
    ys = [c[1] for c in curve]
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    ax.plot(xs, ys, "o-")
    if method == "C":
        ax.set_xlabel("number of active ESAs k")
        ax.set_ylabel("best certified mu")
        ax.set_title("best mu with k ESAs (proven)")
    else:
        ax.set_xlabel("alpha")
        ax.set_ylabel("certified mu")
        ax.set_title("mu(alpha)")
        # the searched alphas are log-spaced and mu spans decades: show both on log axes
        if all(x > 0 for x in xs) and all(0 < y < math.inf for y in ys):
            ax.set_xscale("log")
            ax.set_yscale("log")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _esas(gamma: Sequence[int]) -> str:
    return "{" + ", ".join(str(i + 1) for i, g in enumerate(gamma) if g) + "}"


def _paper_section(doc: Mapping[str, Any]) -> str:
    method = doc["method"]
    p0 = doc["periods"][0]
    cfg = doc["config"]
    if len(p0["gamma"]) != len(PAPER_TABLE_I[method][4]):
        return (
            "## Differences from the paper\n\n"
            f"The paper's Table I is for its 8-ESA example; this network has "
            f"{len(p0['gamma'])} ESAs, so there is no row to compare with.\n"
        )
    paper = PAPER_TABLE_I[method]
    wall = sum(r.get("wall_s") or 0.0 for r in doc["solver"])
    rows = [
        ["paper", paper[0], paper[1], paper[2], paper[3], _esas(paper[4])],
        ["this design", p0["alpha"], p0["mu"], sum(p0["gamma"]), wall, _esas(p0["gamma"])],
    ]
    net = cfg["network"]
    topo = f"{net['fibres']} fibre(s) of {net['esas_per_fibre']} ESAs"
    notes = [
        f"Topology: {topo}. The paper's wording allows a 16-mass chain or two fibres of 4 ESAs; "
        "the default is the chain, the only reading under which Table I's selections are "
        "stabilising.",
        f"Disturbance model: `{cfg['performance']['disturbance_model']}`. With the disturbance "
        "on every channel (`external`) no proper subset reaches the paper's targets; with it "
        "entering through the active ESAs (`actuator`, the force map's offset and "
        "linearisation error) subsets give paper-like values.",
        "Signs: the paper's first LMI implies u = -Y P^-1 x while its output LMI carries "
        "C P + D Y; here u = -K x throughout and the output term is C P - D_S Y, with only the "
        "applied inputs in p.",
        "mu is certified from P and K after every solve (mu0, mu1 recomputed from the LMIs), "
        "never taken from a solver's objective or status.",
        "alpha: mu decreases with alpha while u_max is inactive, so 'best alpha' depends on "
        f"the search cap (design.alpha_max = {cfg['design']['alpha_max']}); the mu(alpha) "
        "curve is reported instead of a single optimum.",
        "Time: the paper used YALMIP + MOSEK on a 2017 laptop; Delta t here is the wall time "
        "of this machine's solver stages, summed.",
    ]
    if sum(p0["gamma"]) != paper[2] and method in ("B", "C"):
        how = (
            "the branch and bound proves this count optimal at this alpha and target"
            if method == "C"
            else "slicing added ESAs in the SCA's rank order until the target held"
        )
        notes.append(
            f"Selection size: {sum(p0['gamma'])} ESA(s) here against the paper's {paper[2]}. "
            "Under the `actuator` model a selection also decides where the disturbance enters, "
            f"so fewer ESAs also means fewer disturbance channels; {how}."
        )
    if abs(p0["alpha"] - paper[0]) > 1e-9:
        notes.append(f"alpha = {_fmt(p0['alpha'])} here against the paper's {paper[0]}.")
    return (
        "## Differences from the paper (Table I, Scenario " + method + ")\n\n"
        + _table(["", "alpha", "mu", "sum Gamma", "Delta t [s]", "Gamma"], rows)
        + "\n\n"
        + "\n".join(f"- {n}" for n in notes)
        + "\n"
    )


def _rotation_lines(details: Mapping[str, Any]) -> list[str]:
    """A rotation's bounds on the schedule's cost and, with damaged ESAs, what they cost."""
    rot = details.get("rotation")
    if rot is None:
        return []
    out = ["", f"Schedule cost sum_j (mu^j + w |Gamma^j|) = {_fmt(rot['cost'])}, lower bound "
           f"{_fmt(rot['lower'])}, gap {_fmt(rot['gap'])} "
           f"({'proven optimal' if rot['proven'] else 'not proven: time limit'}; "
           f"{rot['sdps']} SDPs)."]
    dmg = details.get("damage")
    if dmg is not None and dmg.get("cost_undamaged") is not None:
        out += ["", f"ESAs {dmg['damaged']} damaged: cost {_fmt(dmg['cost_undamaged'])} with "
                f"every ESA available -> {_fmt(dmg['cost'])} ({dmg['loss_percent']:+.2f} %); "
                f"mu per period {[_fmt(v) for v in dmg['mu_undamaged']]} -> "
                f"{[_fmt(v) for v in dmg['mu']]}."]
    elif dmg is not None:
        out += ["", f"ESAs {dmg['damaged']} damaged; the intact rotation could not be "
                f"designed for comparison: {dmg.get('undamaged_error')}"]
    return out


def render_report(doc: Mapping[str, Any], figures: Sequence[str]) -> str:
    """report.md for a design document, referencing the figure files by name."""
    cfg = doc["config"]
    perf = cfg["performance"]
    ver = doc["verification"]
    out = [
        f"# Design report: {cfg['name']}",
        "",
        f"- design hash: `{doc['hash']}`",
        f"- method: {doc['method']}; created {doc['created']}",
        f"- overrides from the command line: {doc.get('overrides') or 'none'}",
        f"- verification: **{'passed' if ver['passed'] else 'FAILED'}**",
        "",
        "## Result",
        "",
    ]
    rows = []
    for j, p in enumerate(doc["periods"]):
        b = p["bounds"]
        rows.append(
            [j, _esas(p["gamma"]), sum(p["gamma"]), p["alpha"], p["mu"],
             None if p["mu"] is None else p["mu"] ** 2, p["mu0"], p["mu1"],
             b.get("lower"), b.get("upper"), b.get("gap")]
        )
    out.append(_table(
        ["period", "active ESAs", "sum Gamma", "alpha", "mu", "mu^2", "mu0", "mu1",
         "lower", "upper", "gap"], rows))
    sched = doc["schedule"]
    out += [
        "",
        f"Schedule: periods {sched['order']} in a cycle, dwell {sched['dwell_s']} s.",
    ]
    out += _rotation_lines(doc.get("method_details", {}))
    if len(doc["periods"]) > 1:
        out += ["", "Every period's own loop (the tables below give period 0 in full):", ""]
        out.append(_table(
            ["period", "Hurwitz", "max ||p||", "mu rho", "spectral radius", "mu_sampled",
             "passed"],
            [[j, v["hurwitz"], v["sim"]["max_p_norm"], v["sim"]["bound_p"],
              v["sampled"]["spectral_radius"], v["sampled"]["mu_sampled"], v["passed"]]
             for j, v in enumerate(ver.get("periods", []))]))
    if "switching" in ver:
        sw = ver["switching"]
        out += ["", "Switching between periods (dwell-time certificate and simulation across "
                "every switch):", ""]
        out.append(_table(["quantity", "value"], [[k, v] for k, v in sw.items()
                                                  if not isinstance(v, list | dict)]))
    out += ["", "## Certificate: largest eigenvalue of each LMI (<= 0 holds)", ""]
    out.append(_table(
        ["period", "decay", "output", "input", "lambda_min(P)"],
        [[j, p["lmi_max_eig"].get("decay"), p["lmi_max_eig"].get("output"),
          p["lmi_max_eig"].get("input"), p["lmi_max_eig"].get("p_min")]
         for j, p in enumerate(doc["periods"])]))
    sim, smp = ver["sim"], ver["sampled"]
    out += [
        "",
        "Eigenvalues are those of the LMIs in the solver's scaled coordinates x = T z, at the "
        "mu0, mu1 the method claimed.",
        "",
        "## Verification",
        "",
        f"Continuous closed loop, d(t) = {cfg['simulation']['disturbance_amplitude_N']} "
        f"cos({cfg['simulation']['disturbance_omega_rad_s']} t) on every disturbance channel, "
        f"x0 = 0, t in [0, {sim['t_end']}] s (exact discretisation):",
        "",
        _table(
            ["check", "value", "limit", "ok"],
            [
                ["Hurwitz: max Re(eig)", ver["max_real_eig"], "< 0", ver["hurwitz"]],
                ["max ||p(t)||", sim["max_p_norm"], sim["bound_p"],
                 sim["max_p_norm"] <= sim["bound_p"] * (1 + 1e-6)],
                ["max ||u(t)|| [N]", sim["max_u_norm"], sim["u_max"],
                 sim["max_u_norm"] <= sim["u_max"] * (1 + 1e-6)],
                ["max |u_i(t)| [N]", sim["max_abs_u"], "(informative)", None],
            ],
        ),
        "",
        f"The firmware's loop: sampled at {smp['rate_hz']} Hz (ZOH), alpha-beta estimator "
        f"(a = {_fmt(doc['estimator']['alpha'])}, b = {_fmt(doc['estimator']['beta'])}, "
        f"critically damped at {_fmt(doc['estimator']['bandwidth_hz'])} Hz), positions only:",
        "",
        _table(
            ["quantity", "value"],
            [
                ["gains the loop runs", smp.get("gains")],
                *_firmware_certificate_rows(ver),
                ["spectral radius of the augmented loop", f"{smp['spectral_radius']:.8f}"],
                # None (NaN in the record) where no firmware timing model applies
                ["the board's loop delay [ms] (sample age + step, firmware/timing.py)",
                 _fmt(None if smp.get("loop_delay_s") is None else 1e3 * smp["loop_delay_s"])],
                ["spectral radius with that delay", _fmt(smp.get("spectral_radius_delayed"))],
                *_board_rows(smp.get("board"), doc["periods"][0]["mu"]),
                *_noise_rows(smp.get("noise"), cfg["firmware"]["adc"]),
                ["mu_sampled = max ||p_k|| / rho", smp["mu_sampled"]],
                ["continuous simulation max ||p|| / rho", smp["mu_continuous_sim"]],
                ["margin 1 - mu_sampled / mu (>= -tolerance passes)", smp["margin"]],
                ["tolerance", smp["tolerance"]],
                ["deviation from the continuous simulation", smp["deviation"]],
                ["per-ESA force range [N]", smp["force_limit_N"]],
                ["max |u_i| demanded [N]", smp["max_abs_u_demand"]],
                ["disturbance amplitude with no saturation [N]", smp["linear_amplitude_N"]],
                ["saturates at the configured amplitude", smp["saturates"]],
                ["mu with saturation", smp["mu_saturated"]],
                ["saturation judged (performance.per_actuator_limit)", smp["saturation_judged"]],
                ["max |position| in the sampled loop [m]", smp.get("max_abs_position_m")],
                ["ADC valid window around zero [m]", smp.get("adc_range_m")],
                ["sampled check ok", smp["ok"]],
            ],
        ),
        "",
        *_sweep_lines(smp.get("estimator_sweep"), cfg["firmware"]["estimator_bandwidth_hz"]),
    ]
    if smp["saturates"] and not smp["saturation_judged"]:
        out += [
            f"**Note:** the configured disturbance needs up to {_fmt(smp['max_abs_u_demand'])} N "
            f"per ESA but the force-voltage map gives only {_fmt(smp['force_limit_N'])} N; the "
            "certificate holds for disturbance amplitudes up to "
            f"{_fmt(smp['linear_amplitude_N'])} N, where no ESA saturates. Set "
            "`performance.per_actuator_limit = true` to make this a pass criterion.",
            "",
        ]
    mp, ar = smp.get("max_abs_position_m"), smp.get("adc_range_m")
    if mp is not None and ar is not None and mp > ar:
        out += [
            f"**Note:** in this scenario the coil positions reach {_fmt(mp)} m, beyond the "
            f"ADC's valid window of +-{_fmt(ar)} m around zero; on the board the firmware "
            "would report a sensor fault. Lower the disturbance amplitude or recalibrate "
            "`[firmware.adc]` (metres_per_count).",
            "",
        ]
    if ver.get("reasons"):
        out += ["Failures:", ""] + [f"- {r}" for r in ver["reasons"]] + [""]
    out += ["## Solver records", ""]
    out.append(_table(
        ["stage", "solver", "status", "iterations", "tolerance", "wall [s]"],
        [[r.get("stage"), r.get("solver"), r.get("status"), r.get("iterations"),
          r.get("tolerance"), r.get("wall_s")] for r in doc["solver"][:60]]))
    if len(doc["solver"]) > 60:
        out.append(f"\n({len(doc['solver']) - 60} more records in design.json)")
    if doc.get("curve"):
        xlabel = "k (ESAs)" if doc["method"] == "C" else "alpha"
        out += ["", "## Curve", "", _table([xlabel, "mu"], doc["curve"])]
    out += ["", "## Figures", ""]
    out += [f"![{f}]({f})" for f in figures]
    out += ["", _paper_section(doc)]
    out += [
        "## Output p and input u",
        "",
        f"p = C x + D_S u with C = [{perf['position_weight']} I, {perf['velocity_weight']} I], "
        f"D = [{perf['input_weight']} I; 0]; rho = {perf['rho']}, u_max = {perf['u_max_N']} N.",
        "",
    ]
    return "\n".join(out)

"""The designer's sub-commands of ``exo``: ``design``, ``pareto`` and ``config``.

Every user mistake is raised as :class:`~designer.exceptions.ExoUserError` before anything is
written, so designer/cli.py turns it into exit status 2 with the message and no output dir.
A design that fails its own verification exits 1 with the reasons.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from designer.config import BUILTIN_CONFIGS, Config, builtin_config_text, load_config
from designer.exceptions import ConfigError, VerificationFailed

__all__ = ["apply_overrides", "parse_damaged", "register"]


def _progress(line: str) -> None:
    print(f"exo: {line}", file=sys.stderr, flush=True)


def parse_damaged(text: str, n_esa: int) -> list[int]:
    """``--damaged 3,6`` as a sorted list of 1-based ESA numbers, checked against the network."""
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise ConfigError(
            f"--damaged {text!r}: give a comma-separated list of ESA numbers 1..{n_esa}, "
            "e.g. --damaged 3,6"
        )
    out: list[int] = []
    for t in items:
        try:
            i = int(t)
        except ValueError:
            raise ConfigError(
                f"--damaged {text!r}: {t!r} is not an ESA number; give integers 1..{n_esa} "
                "separated by commas, e.g. --damaged 3,6"
            ) from None
        if not 1 <= i <= n_esa:
            raise ConfigError(
                f"--damaged {text!r}: ESA {i} does not exist, the network has ESAs 1..{n_esa}; "
                "number ESAs from 1"
            )
        if i in out:
            raise ConfigError(f"--damaged {text!r}: ESA {i} is listed twice; list each once")
        out.append(i)
    if len(out) == n_esa:
        raise ConfigError(
            f"--damaged {text!r}: every ESA is marked damaged, nothing is left to actuate; "
            "leave at least one ESA available"
        )
    return sorted(out)


def apply_overrides(cfg: Config, args: argparse.Namespace) -> tuple[Config, dict[str, Any]]:
    """Apply --method, --alpha and --damaged to the config, validated like the file."""
    raw = cfg.model_dump()
    changed: dict[str, Any] = {}
    method = getattr(args, "method", None)
    if method:
        raw["design"]["method"] = method
        changed["design.method"] = method
    alpha = getattr(args, "alpha", None)
    if alpha is not None:
        if not alpha > 0:
            raise ConfigError(f"--alpha {alpha}: the decay rate must be > 0, e.g. --alpha 0.1")
        raw["design"]["alpha"] = alpha
        changed["design.alpha"] = alpha
    workers = getattr(args, "workers", None)
    if workers is not None:
        if workers < 1:
            raise ConfigError(f"--workers {workers}: give at least 1 (1 runs serially)")
        raw["design"]["workers"] = workers
        changed["design.workers"] = workers
    scheduler = getattr(args, "scheduler", None)
    if scheduler is not None:
        from designer.parallel import check_scheduler

        check_scheduler(scheduler)
        raw["design"]["scheduler"] = scheduler
        changed["design.scheduler"] = scheduler
    damaged = getattr(args, "damaged", None)
    if damaged is not None:
        lst = parse_damaged(damaged, cfg.network.n_esa)
        raw["periods"]["damaged"] = lst
        changed["periods.damaged"] = lst
    if not changed:
        return cfg, changed
    try:
        return Config.model_validate(raw), changed
    except ValidationError as exc:
        what = "; ".join(e["msg"].removeprefix("Value error, ") for e in exc.errors())
        raise ConfigError(f"command-line overrides {changed}: {what}") from None


def _time_limit(value: float | None) -> float | None:
    if value is not None and not value > 0:
        raise ConfigError(f"--time-limit {value}: give a positive number of seconds")
    return value


def _cmd_design(args: argparse.Namespace) -> int:
    from designer.design import run_design, summary, write_design

    cfg, text = load_config(args.config)
    cfg, changed = apply_overrides(cfg, args)
    time_limit = _time_limit(args.time_limit)
    out_dir = Path(args.out) if args.out else Path("out") / cfg.name
    t0 = time.perf_counter()
    _progress(f"designing {cfg.name} with method {cfg.design.method} "
              f"({cfg.network.fibres} x {cfg.network.esas_per_fibre} ESAs)")
    try:
        run = run_design(cfg, text, progress=_progress, time_limit=time_limit, overrides=changed)
    except VerificationFailed as exc:
        print(f"exo design: {exc}", file=sys.stderr)
        return 1
    write_design(run, out_dir)
    _progress(f"wrote {out_dir}/design.json, report.md, design.mat "
              f"in {time.perf_counter() - t0:.1f} s")
    s = summary(run, out_dir)
    if cfg.periods.damaged and cfg.periods.count == 1:
        s["damage"] = _damage_cost(cfg, run.periods[0].synthesis.mu, time_limit)
        d = s["damage"]
        _progress(f"ESAs {d['damaged']} damaged: mu {d['mu_undamaged']:.4g} with every ESA "
                  f"available -> {d['mu']:.4g} ({d['loss_percent']:+.1f} %)")
    if args.json:
        print(json.dumps(s, sort_keys=True))
    else:
        fg, ba = s["firmware_gains"], s["best_alpha"]
        fw = ("" if fg is None else
              f", the firmware's {fg['gain_bits']}-bit gains certified at mu = {fg['mu']:.4g}")
        if ba is not None:
            fw += f" ({ba['mu']:.4g} at alpha = {ba['alpha']:.3g})"
        print(f"method {s['method']}: ESAs {s['active_esas']}, alpha = {s['alpha']:.4g}, "
              f"mu = {s['mu']:.4g} (mu^2 = {s['mu2']:.4g}){fw}, verified; hash "
              f"{s['hash'][:16]}; {out_dir}")
    return 0


def _damage_cost(cfg: Config, mu_damaged: float, time_limit: float | None) -> dict[str, Any]:
    """What the damaged ESAs cost: the same method on the intact network, same alpha rules."""
    import importlib

    from designer.design import METHODS
    from designer.model import build_model

    raw = cfg.model_dump()
    raw["periods"]["damaged"] = []
    intact = Config.model_validate(raw)
    module, name = METHODS[intact.design.method]
    fn = getattr(importlib.import_module(module), name)
    model = build_model(intact)
    result = (fn(model, intact, time_limit=time_limit) if intact.design.method == "C"
              else fn(model, intact))
    mu0 = float(result.synthesis.mu)
    return {
        "damaged": list(cfg.periods.damaged),
        "mu": float(mu_damaged),
        "mu_undamaged": mu0,
        "gamma_undamaged": [int(v) for v in result.synthesis.inputs],
        "loss_percent": 100.0 * (float(mu_damaged) - mu0) / mu0,
    }


def _cmd_pareto(args: argparse.Namespace) -> int:
    from designer.export import jsonable, write_output_dir
    from designer.model import build_model
    from designer.pareto import format_pareto, pareto_front, plot_pareto

    cfg, _ = load_config(args.config)
    cfg, _changed = apply_overrides(cfg, args)
    time_limit = _time_limit(args.time_limit)
    alpha = cfg.design.alpha if cfg.design.alpha is not None else 0.1
    out_dir = Path(args.out) if args.out else Path("out") / f"{cfg.name}-pareto"
    model = build_model(cfg)
    _progress(f"Pareto front of {cfg.name} at alpha = {alpha}")
    res = pareto_front(
        model, alpha, rho=cfg.performance.rho, u_max=cfg.performance.u_max_N,
        p_min_eig=cfg.design.p_min_eig, damaged=tuple(cfg.periods.damaged), progress=_progress,
        time_limit=time_limit, solver=cfg.design.solver, workers=cfg.design.workers,
        scheduler=cfg.design.scheduler,
    )
    rows = [
        {"k": r.k, "mu": r.mu, "mu2": r.mu**2, "esas": r.esas,
         "gamma": None if r.gamma is None else [int(v) for v in r.gamma],
         "lower": r.lower, "upper": r.upper, "proven": r.proven, "sdps": r.sdps,
         "nodes": r.nodes, "gap": r.upper - r.lower if math.isfinite(r.upper) else None}
        for r in res.rows
    ]
    doc = jsonable({
        "config": cfg.name, "alpha": alpha, "disturbance_model": res.disturbance_model,
        "damaged": list(res.damaged), "proven": res.proven, "sdps": res.sdps,
        "nodes": res.nodes, "wall_s": res.wall_s, "rows": rows,
    })

    def write_json(p: Path) -> None:
        p.write_text(json.dumps(doc, sort_keys=True, indent=2) + "\n")

    write_output_dir(out_dir, {"pareto.json": write_json,
                               "pareto.png": lambda p: plot_pareto(res, p)})
    if args.json:
        print(json.dumps({**doc, "out_dir": str(out_dir)}, sort_keys=True))
    else:
        print(format_pareto(res))
        print(f"wrote {out_dir}/pareto.json, pareto.png")
    return 0


def _cmd_config(args: argparse.Namespace) -> int:
    if args.list:
        for name, path in BUILTIN_CONFIGS.items():
            print(f"{name}\t(designer/{path})")
        return 0
    if args.show is None:
        raise ConfigError("exo config: say what to do: --show [NAME|PATH] or --list")
    name = args.show
    if name in BUILTIN_CONFIGS and not Path(name).exists():
        text = builtin_config_text(name)
        load_config(name)  # a built-in config that does not validate is a bug; fail loudly
    else:
        _, text = load_config(name)
    sys.stdout.write(text)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``design``, ``pareto`` and ``config`` to ``exo``."""
    cfg_help = (
        "a muscle.toml path or a built-in name ("
        + ", ".join(BUILTIN_CONFIGS)
        + "); default: the paper's example"
    )
    p = subparsers.add_parser(
        "design",
        help="design gains and an actuator selection, verify, write design.json",
        description="Design robust L-infinity gains and the actuator selection, verify them "
        "(certificate, simulation, the firmware's sampled loop) and write DIR/design.json, "
        "DIR/report.md, DIR/design.mat and figures. Nothing is written unless the design "
        "verifies.",
    )
    p.add_argument("config", nargs="?", default=None, help=cfg_help)
    p.add_argument("--method", choices=["A", "B", "C"],
                   help="A: all ESAs; B: SCA + slicing; C: branch and bound (default: config)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: out/<config name>)")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("--damaged", metavar="LIST", help="ESAs unavailable, e.g. 3,6 (1-based)")
    p.add_argument("--alpha", type=float, help="design at this fixed decay rate")
    p.add_argument("--time-limit", type=float, metavar="S",
                   help="seconds for the branch-and-bound searches (method C, a rotation)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local processes for the SDPs of the alpha search (default: one per "
                   "core) and of method C's branch and bound (default 1)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run the alpha search's and the branch and bound's SDPs on this Dask "
                   "cluster")
    p.set_defaults(func=_cmd_design)

    q = subparsers.add_parser(
        "pareto",
        help="best mu for every number of active ESAs, proven, as a table and a plot",
    )
    q.add_argument("config", nargs="?", default=None, help=cfg_help)
    q.add_argument("--alpha", type=float, help="decay rate (default: design.alpha, else 0.1)")
    q.add_argument("--out", metavar="DIR", help="output folder (default: out/<name>-pareto)")
    q.add_argument("--json", action="store_true", help="print the front as JSON on stdout")
    q.add_argument("--damaged", metavar="LIST", help="ESAs unavailable, e.g. 3,6 (1-based)")
    q.add_argument("--time-limit", type=float, metavar="S",
                   help="seconds for the search; then every row reports its best certified "
                   "selection and a lower bound")
    q.add_argument("--workers", type=int, metavar="N",
                   help="local processes solving the search's SDPs at once (default 1)")
    q.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="solve the search's SDPs on this Dask cluster")
    q.set_defaults(func=_cmd_pareto)

    c = subparsers.add_parser("config", help="show a built-in or a given config")
    c.add_argument("--show", nargs="?", const="paper", metavar="NAME|PATH",
                   help="print a config (default: the built-in paper example)")
    c.add_argument("--list", action="store_true", help="list the built-in configs")
    c.set_defaults(func=_cmd_config)

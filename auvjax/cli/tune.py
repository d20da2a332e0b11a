"""``auvjax tune``: gains that minimise a robust objective over a spec's operating conditions, by
gradient descent through the simulation, judged on a fresh sample."""

from __future__ import annotations

import argparse
import math
import sys

from ..systems.schema import InvalidInput
from ._common import add_devices, add_out, add_seed, configure_devices

NAME = "tune"


def add_parser(sub) -> argparse.ArgumentParser:
    from ..studies.tune import METRICS, STATS

    p = sub.add_parser(
        NAME,
        help="design gains: minimise a robust objective over a spec's operating conditions by gradient",
        description="Choose a controller's gains that minimise a statistic of a metric over the operating "
        "conditions of a spec's [random] inputs at its [base] (default: currents up to 0.5 m/s from any "
        "direction and initial poses in the box), by gradient descent through the simulation (optax Adam, "
        "restarts batched with vmap, one training sample for every step), and judge them, the default gains "
        "and a grid search on the same budget on a fresh sample, with intervals. Writes tune.json, "
        "comparison.csv, convergence.png and comparison.png.",
    )
    p.add_argument("spec", nargs="?", help="spec whose [random] and [base] give the operating conditions")
    p.add_argument(
        "--objective",
        default="q95:tail_pos_err",
        help=f"STAT:METRIC, STAT {STATS}, METRIC one of {', '.join(METRICS)} (default: %(default)s)",
    )
    p.add_argument("--controller", help="shipped name or module:function (default: the spec's)")
    p.add_argument(
        "--theorem",
        action="store_true",
        help="search only where Theorem 1's conditions hold (the paper's law)",
    )
    p.add_argument(
        "--budget", type=int, default=100_000, help="simulations per search (default: %(default)s)"
    )
    p.add_argument("--restarts", type=int, default=4, help="batched restarts (default: %(default)s)")
    p.add_argument("--batch", type=int, default=64, help="training conditions (default: %(default)s)")
    p.add_argument(
        "--evaluate", type=int, default=10_000, help="fresh conditions judged on (default: %(default)s)"
    )
    add_seed(p, "(default: %(default)s)")
    p.add_argument(
        "--lr",
        type=float,
        default=0.02,
        help="Adam's step in the free parameters, each gain's box mapped to [0, 1] (default: %(default)s)",
    )
    p.add_argument(
        "--box",
        action="append",
        metavar="GAIN=LO:HI",
        help="a gain's range (default: default/10 .. 10 default; ILOS's U_a: 0.1 .. 2 x the reference's "
        "speed u_d, on remus100 at most its top speed less u_d)",
    )
    p.add_argument("--force-limit", type=float, default=math.inf, help="penalise peak |F_u| above this [N]")
    p.add_argument("--force-weight", type=float, default=10.0, help="its weight (default: %(default)s)")
    p.add_argument(
        "--energy-weight", type=float, default=0.0, help="weight of the energy (default: %(default)s)"
    )
    add_devices(p)
    p.add_argument(
        "--no-validation",
        action="store_true",
        help="choose the result on the training sample (default: on a validation sample, early stopping)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_out(p, "results/tune/<spec name>")
    return p


def _box(text: str) -> tuple[str, tuple[float, float]]:
    name, sep, rng = text.partition("=")
    lo, sep2, hi = rng.partition(":")
    try:
        if not (sep and sep2 and name):
            raise ValueError
        return name, (float(lo), float(hi))
    except ValueError:
        raise InvalidInput(f"--box must be GAIN=LO:HI (e.g. k1=0.1:5), got {text!r}") from None


def run(args: argparse.Namespace) -> int:
    from ..studies import spec as spec_mod
    from ..studies import tune

    configure_devices(args.devices)  # (first: a 6-DOF plant's design model is computed with JAX)
    spec = spec_mod.load(args.spec) if args.spec else tune.default_spec()
    if args.controller:
        spec = tune.with_controller(spec, args.controller)
    system = next(iter(spec.systems.values()))
    objective = tune.parse_objective(
        args.objective,
        force_limit=args.force_limit,
        force_weight=args.force_weight,
        energy_weight=args.energy_weight,
    )
    cfg = tune.TuneConfig(
        objective=objective,
        theorem=args.theorem,
        budget=args.budget,
        restarts=args.restarts,
        batch=args.batch,
        seed=args.seed,
        lr=args.lr,
        evaluate=args.evaluate,
        boxes=tuple(_box(b) for b in args.box or ()),
        validation=not args.no_validation,
    )
    cfg.validate()
    tune.check_spec(spec, system)  # refused before the output folder is made or anything printed
    tune.space_of(spec, system, cfg)  # (a box out of range too)
    out = args.session.out(args.out or f"results/tune/{spec.name}")
    controller = tune.controller_of(system).name
    print(
        f"tuning {controller}'s gains on {tune.plant_name(system)} for {objective.name} over the operating "
        f"conditions of {spec.name}: "
        f"{cfg.restarts} restarts x {cfg.batch} cases, {cfg.budget:,} simulations for each search"
        + (", inside Theorem 1's conditions" if cfg.theorem else "")
    )
    result = tune.tune(spec, system, cfg, progress=not args.no_progress)
    tune.write(result, out)
    summarise(result, objective)
    print(f"wrote {out}/tune.json, comparison.csv, convergence.png and comparison.png")
    return 0


def summarise(result: dict, objective) -> None:
    """What tune prints: each design on the fresh cases, the tuned gains, who beats whom, and the
    gains on a face of their box or past what the step resolves."""
    from ..studies.stability import Stability

    ev = result["evaluation"]
    parts = []
    for name in ("default", "grid search", "tuned"):
        o = ev[name]["objective"]
        parts.append(f"{name} {o['value']:.4g} [{o['ci_low']:.4g}, {o['ci_high']:.4g}]")
    for name in ("tuned", "default", "grid search"):
        st = Stability.from_dict(ev[name]["stability"])
        print(f"{name}: {st.line()}")
    plant = result.get("plant", "fossen-3dof")
    print(
        f"{objective.stat} of {ev['metric']} on {ev['n']:,} fresh cases on {plant}: "
        + ", ".join(parts)
        + f" ({ev['tuned']['objective']['interval']})"
    )
    gains = ", ".join(f"{k}={v:.4g}" for k, v in result["tuned"]["gains"].items())
    c = result["theorem1"]["tuned"]
    theorem = "Theorem 1" if plant == "fossen-3dof" else f"Theorem 1 (for the design model, not {plant})"
    cert = (
        "" if c is None else f"; {theorem} " + ("holds" if c["holds"] else "fails: " + ", ".join(c["failed"]))
    )
    tuned = Stability.from_dict(ev["tuned"]["stability"])
    caveat = (
        ""
        if tuned.converges
        else f"; the loop with them is not judged to converge on {plant} ({tuned.verdict}): the statistics "
        "above are what the horizon showed, not a converged tracking error"
    )
    print(f"tuned gains on {plant}: {gains}{cert}{caveat}")
    for other, verdict in ev["tuned beats"].items():
        d = ev["paired"][other]
        pair = (
            ""
            if d is None
            else f"; difference {d['difference']:+.4g} [{d['ci_low']:+.4g}, {d['ci_high']:+.4g}], "
            f"{d['interval']}"
        )
        what = (
            "yes" if verdict["intervals apart"] else ("yes on the same cases" if verdict["paired"] else "no")
        )
        if verdict.get("worse"):
            what = "no: the tuned design is worse, significantly (keep the other's gains)"
        apart = "intervals apart" if verdict["intervals apart"] else "intervals overlap"
        print(f"tuned beats {other}: {what} ({apart}{pair})")
    boxes = result["space"]["boxes"]
    for name, at in result["tuned"]["on_box_face"].items():
        lo, hi = boxes[name]
        if at["set by"] == "(12)":
            print(
                f"note: tuned {name} is at the {at['face']} end of its range [{lo:.4g}, {hi:.4g}], where "
                "Theorem 1's (12) stops holding: the certified optimum lies on the theorem's boundary "
                "(without --theorem the search may go further)"
            )
            continue
        if at["set by"] == "top speed":
            print(
                f"note: tuned {name} is at the {at['face']} end of its range [{lo:.4g}, {hi:.4g}], where "
                f"the surge command u_d + {name} reaches {plant}'s top speed: the vehicle can follow no "
                "larger one"
            )
            continue
        print(
            f"auvjax: warning: tuned {name} is at the {at['face']} end of its box [{lo:.4g}, {hi:.4g}]: "
            f"the optimum may lie beyond it; widen it with --box {name}=LO:HI",
            file=sys.stderr,
        )
    acc = result["accuracy"]
    if not acc["ok"]:
        print(
            f"auvjax: warning: the tuned gains' {acc['metric']} moves by more than 1e-3 + 1% in "
            f"{acc['cases_moved'] + acc['finiteness_changed']} of {acc['cases']} fresh cases (up to "
            f"{acc['max_change']:.3g}) against {acc['against']}: a smaller [sim] dt would judge them better",
            file=sys.stderr,
        )

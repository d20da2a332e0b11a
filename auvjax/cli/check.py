"""``auvjax check``: Theorem 1's claims tested on sampled gain sets; exit 1 on a counterexample."""

from __future__ import annotations

import argparse
import sys

from ..systems.schema import InvalidInput
from ._common import (
    add_devices,
    add_out,
    add_seed,
    add_vehicle_flags,
    configure_devices,
    study_inputs,
    system_for,
    warn,
)

NAME = "check"


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        help="test Theorem 1's claims on sampled gain sets; exit 1 on a counterexample",
        description="Sample gain sets that satisfy Theorem 1 (for the given vehicle), currents up "
        "to --vc-max and initial states in a box, simulate them, and test the theorem's claims. "
        "Exit code 0: no counterexample, every claim judged and the loop judged to converge; 1: a "
        "counterexample (written to check.json with a reproducer), a claim judged on no case, or a "
        "stability verdict other than converges.",
    )
    p.add_argument("--samples", type=int, help="gain sets / cases (default: 512, or what --epsilon needs)")
    p.add_argument(
        "--epsilon",
        type=float,
        help="draw the fewest cases that certify P(a claim fails) <= EPSILON at --confidence when "
        "none fails (e.g. 1e-3)",
    )
    p.add_argument(
        "--confidence",
        type=float,
        default=0.99,
        help="confidence shared by the claims' bounds (Bonferroni; default: %(default)s)",
    )
    add_seed(p)
    p.add_argument("--vc-max", type=float, default=0.5, help="largest current [m/s] (default: %(default)s)")
    p.add_argument(
        "--gains", help="CSV of gain sets to check instead of sampling (columns k1, k2, k3, k4, r_d)"
    )
    p.add_argument(
        "--search",
        choices=("random", "gradient"),
        default="random",
        help="gradient: also search the worst initial state and current of the gain sets closest "
        "to their bound by gradient ascent (default: %(default)s)",
    )
    p.add_argument(
        "--controller",
        help="an implementation of laws (3), (4) to check (gains k1..k4; default: the paper's)",
    )
    p.add_argument(
        "--t-final",
        type=float,
        help="horizon [s] (default: 120; a case whose slowest linear mode has not decayed by e^-8 "
        "before the tail window is undecided)",
    )
    p.add_argument("--tail", type=float, help="window [s] at the end for the tail metrics (default: 30)")
    add_vehicle_flags(p)
    add_devices(p)
    add_out(p, "results/check")
    return p


def config(args: argparse.Namespace, vehicle: dict):
    """The check's configuration from the flags (``--epsilon`` chooses the samples)."""
    from ..studies import check

    settings = {"seed": args.seed, "vc_max": args.vc_max, "base": vehicle}
    for name in ("t_final", "tail"):
        if getattr(args, name) is not None:
            settings[name] = getattr(args, name)
    if args.epsilon is not None:
        if args.samples is not None:
            raise InvalidInput("give --samples or --epsilon (which chooses the samples), not both")
        if args.gains:
            raise InvalidInput("--epsilon chooses how many gain sets to draw; with --gains they are given")
        cfg = check.CheckConfig.certifying(args.epsilon, args.confidence, **settings)
    else:
        cfg = check.CheckConfig(
            samples=512 if args.samples is None else args.samples, confidence=args.confidence, **settings
        )
    cfg.validate()
    return cfg


def run(args: argparse.Namespace) -> int:
    from ..studies import check

    configure_devices(args.devices)  # (first: a 6-DOF plant's design model is computed with JAX)
    vehicle, _ = study_inputs(args, keys=())
    cfg = config(args, vehicle)
    system = system_for(args)
    gains = check.read_gains(args.gains) if args.gains else None
    out = args.session.out(args.out)  # (before the compute: a refusal loses none)
    report, table = check.run_check(cfg, gains=gains, system=system)
    if args.search == "gradient":
        report = check.gradient_search(report, table, cfg, system=system)
    check.write(report, table, cfg, out, system)
    summarise(report, cfg, args.epsilon, out, system.name, args.spell)
    failed = False
    if report["counterexamples"]:
        print(f"COUNTEREXAMPLES: {len(report['counterexamples'])} (see {out}/check.json)", file=sys.stderr)
        failed = True
    blind = check.undecided(report)
    if blind:
        need = report["horizon_needed"]
        print(
            f"UNDECIDED: {', '.join(blind)} judged on 0 cases, so the check says nothing about "
            f"{'it' if len(blind) == 1 else 'them'}; the horizon that judges every case: "
            f"{args.spell('t_final')} {need['t_final']:g} {args.spell('tail')} {need['tail']:g}",
            file=sys.stderr,
        )
        failed = True
    if report["stability"]["verdict"] != "converges":
        failed = True
    if not failed:
        print("no counterexample found, every claim judged, and the judged cases converge")
    return 1 if failed else 0


def summarise(report: dict, cfg, epsilon: float | None, out, name: str, spell=None) -> None:
    """What the check prints: what was checked, the claims failed, what the cases license."""
    from ..studies import check
    from ..studies.scenarios import vehicle_line

    cons = report["conservatism"]
    print(
        f"checked {report['n_cases']:,} cases of {name} "
        f"({'given gain sets' if report['planted'] else 'gain sets satisfying Theorem 1'}, "
        f"V_C <= {cfg.vc_max:g} m/s, seed {cfg.seed}, {vehicle_line(cfg.base)}); "
        f"{report['undecided']} too slow for the horizon to judge convergence, "
        f"{report['bound_not_judged_short_tail']} more under a current whose circle is slower than the "
        f"{cfg.tail:g} s tail window (their bound claim is not judged)"
    )
    print(f"claims failed: {report['claims']}")
    from ..studies.stability import Stability

    print(Stability.from_dict(report["stability"]).line(spell))
    if report["violating_conditions"]:
        print(
            f"note: {report['violating_conditions']} of the given gain sets violate Theorem 1's conditions "
            "for this vehicle: the theorem claims nothing for them, and a claim failed there is no "
            "counterexample to it (check.json: conditions_hold)",
            file=sys.stderr,
        )
    g = report["guarantee"]
    print(
        f"what the sampled cases license, with confidence {g['confidence']:g} for the "
        f"{g['bonferroni_claims']} claims together (Bonferroni; one-sided Clopper-Pearson), about the "
        "check's sampling distribution, not a worst case over the box:"
    )
    for c, v in g["claims"].items():
        if not v.get("applies", True):
            print(f"  {c}: not judged ({name} reports no V3)")
            continue
        if v["undecided"]:
            print(f"  {c}: undecided (judged on 0 cases; {v['judged_on']})")
            continue
        print(
            f"  P({c} fails) <= {v['epsilon']:.3g}  ({v['counterexamples']} of {v['n_cases']:,} cases: "
            f"{v['judged_on']})"
        )
    short = check.uncertified(report, epsilon) if epsilon is not None else []
    if short:
        warn(f"--epsilon {epsilon:g} not certified for {', '.join(short)}")
    ratio = report["max_tail_over_lyapunov_bound"]
    if ratio is not None:
        print(f"largest empirical ultimate bound / Lyapunov bound: {ratio:.3g}")
    if "gradient_search" in report:
        gs = report["gradient_search"]
        print(
            f"gradient search on the {gs['gain_sets']} gain sets closest to their bound: largest ratio "
            f"{gs['max_tail_over_lyapunov_bound']:.3g}"
        )
    print(
        f"conservatism: {cons['converging_anyway']} of {cons['violating_gain_sets']} gain sets that violate "
        f"the conditions converge anyway ({cons['share']:.1%})"
    )
    print(f"wrote {out}/check.json and worst_case.png")

"""``auvjax estimate``: the probability that a metric exceeds a threshold under a spec's random
inputs (cross-entropy importance sampling, or plain Monte Carlo)."""

from __future__ import annotations

import argparse

from ._common import add_out, add_seed

NAME = "estimate"


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        help="probability that a metric exceeds a threshold under a spec's random inputs",
        description="P(metric > threshold) when the spec's [random] inputs are drawn from their "
        "distributions (its grid fixed), by cross-entropy importance sampling on the engine (ce) or "
        "plain Monte Carlo (mc), with a 95% interval; writes estimate.json, estimate.png and the "
        "final draws with their weights (samples.parquet).",
    )
    p.add_argument("spec", help="sweep spec file: its [random] inputs and distributions, [base], [sim]")
    p.add_argument("--metric", required=True, help="a metric of the results table, e.g. tail_pos_err")
    p.add_argument("--threshold", type=float, required=True, help="the failure level: metric > threshold")
    p.add_argument("--budget", type=int, default=10_000, help="simulations in all (default: %(default)s)")
    add_seed(p, "seed of the draws (default: %(default)s)")
    p.add_argument("--method", choices=("ce", "mc"), default="ce", help="(default: %(default)s)")
    add_out(p, "results/<spec name>-estimate")
    return p


def run(args: argparse.Namespace) -> int:
    from ..studies import estimate
    from ..studies import spec as spec_mod

    spec = spec_mod.load(args.spec)
    cfg = estimate.EstimateConfig(args.metric, args.threshold, args.budget, args.seed, args.method)
    cfg.validate(spec)
    spec_mod.check_systems(spec)  # (a nonsense path, named as the spec sets it, before any output)
    out = args.session.out(args.out or f"results/{spec.name}-estimate")  # (before the compute)
    result = estimate.estimate(spec, cfg)
    names = [s.name for s in spec.systems.values()]  # what it speaks for: the law and the plant
    result["systems"] = [s.describe() for s in spec.systems.values()]
    estimate.write(result, spec, out)
    p = result["p"]
    what = f"P({args.metric} > {args.threshold:g}) of {', '.join(names)} under {spec.name}'s [random] inputs"
    if result["degenerate"]:
        print(f"{what}: degenerate: {result['degenerate']}")
    else:
        extra = ""
        if result["method"] == "ce":
            extra = (
                f"; effective sample size {result['ess']:.3g}, as precise as "
                f"{result['mc_equivalent_simulations']:,.0f} plain Monte Carlo draws"
            )
        print(
            f"{what}: {p:.3g} (95% [{result['ci_low']:.3g}, {result['ci_high']:.3g}], {result['interval']}; "
            f"{result['n_simulations']:,} simulations, {result['method']}{extra})"
        )
    print(f"wrote {out}/estimate.json, estimate.png and samples.parquet")
    return 0

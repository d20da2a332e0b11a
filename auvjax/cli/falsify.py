"""``auvjax falsify``: the worst case of a metric, searched by gradient ascent through the
simulation, against random sampling on the same budget."""

from __future__ import annotations

import argparse
import math

from ..systems.schema import InvalidInput
from ._common import (
    add_devices,
    add_out,
    add_seed,
    add_vehicle_flags,
    configure_devices,
    gains_of,
    spec_base,
    study_inputs,
    system_for,
)

NAME = "falsify"


def add_parser(sub) -> argparse.ArgumentParser:
    from ..studies.falsify import METRICS

    p = sub.add_parser(
        NAME,
        help="search the worst case of a metric by gradient ascent through the simulation",
        description="Maximise a metric over the initial-state box, the current's speed (up to "
        "--vc-max) and direction by gradient ascent through the differentiable simulation "
        "(optax Adam, restarts batched with vmap), and compare with random sampling on the same "
        "budget of simulations.",
    )
    p.add_argument(
        "--metric", default="tail_pos_err", help=f"one of {', '.join(METRICS)} (default: %(default)s)"
    )
    p.add_argument("--vc-max", type=float, default=0.5, help="largest current [m/s] (default: %(default)s)")
    p.add_argument("--budget", type=int, default=3000, help="simulations (default: %(default)s)")
    p.add_argument("--restarts", type=int, default=32, help="batched restarts (default: %(default)s)")
    add_seed(p, "(default: %(default)s)")
    p.add_argument(
        "--stressors",
        action="store_true",
        help="also search model error (plant parameters within +-20%%) and the controller's current estimate",
    )
    p.add_argument(
        "--controller",
        help="the controller to search (shipped name or module:function; default: the paper's, or --spec's)",
    )
    add_vehicle_flags(p, gains=True, rd=True)
    add_devices(p)
    add_out(p, "results/falsify")
    return p


def fixed_inputs(args: argparse.Namespace, system) -> tuple[dict, dict]:
    """``(vehicle, inputs held fixed)``: the vehicle, the paper's gains where the System takes
    them, ``r_d``, and what ``--spec``'s ``[base]`` sets that the System takes."""
    vehicle, rest = study_inputs(args)
    takes_k = all(k in system.schema for k in ("k1", "k2", "k3", "k4"))
    if not takes_k and any(k in rest for k in ("k1", "k2", "k3", "k4")):
        raise InvalidInput(f"--k1 .. --k4 are gains of the paper's law; {system.name} does not take them")
    fixed = dict(vehicle)
    if takes_k:
        fixed.update(gains_of(vehicle, rest)._asdict())
    fixed["r_d"] = rest.get("r_d", system.schema.default("r_d") if "r_d" in system.schema else 0.4)
    fixed.update({k: v for k, v in spec_base(args).items() if k in system.schema and k not in fixed})
    system.schema.validate(fixed)
    return vehicle, fixed


def spec_box(args: argparse.Namespace, search: tuple) -> tuple[tuple, object]:
    """``--spec``'s uniform ``[random]`` ranges of the searched inputs (the search box there) and
    the horizon its ``[sim]`` sets (None where it sets none: the search adapts its own)."""
    if not getattr(args, "spec", None):
        return (), None
    import tomllib

    from ..sim.config import Horizon
    from ..studies import spec as spec_mod

    spec = spec_mod.load(args.spec)
    ranges = []
    for a in spec.random:
        if a.name not in search:
            continue
        if a.dist != "uniform":
            raise InvalidInput(
                f"falsify searches a box: [random].{a.name} is {a.dist}; give it as uniform = [low, high] "
                "or leave it out (then the default box)"
            )
        ranges.append((a.name, a.a, a.b))
    sim = tomllib.loads(spec.text).get("sim", {}) if spec.text else {}
    horizon = None
    if "t_final" in sim:
        horizon = Horizon(spec.sim.t_final, spec.sim.dt, spec.sim.tail)
    return tuple(ranges), horizon


def run(args: argparse.Namespace) -> int:
    from ..studies import falsify
    from ..studies.scenarios import vehicle_line

    configure_devices(args.devices)  # (first: a 6-DOF plant's design model is computed with JAX)
    system = system_for(args)
    vehicle, fixed = fixed_inputs(args, system)
    search = (*falsify.BOXED, "V_C", "beta_C", *(falsify.STRESSOR_SEARCH if args.stressors else ()))
    ranges, horizon = spec_box(args, search)
    cfg = falsify.SearchConfig(
        horizon=horizon or falsify.horizon_for(fixed, system),
        metric=args.metric,
        vc_max=args.vc_max,
        budget=args.budget,
        restarts=args.restarts,
        seed=args.seed,
        fixed=tuple(fixed.items()),
        search=search,
        ranges=ranges,
    )
    if ranges:
        print(
            "search box from the spec's [random]: "
            + ", ".join(f"{n} in [{lo:g}, {hi:g}]" for n, lo, hi in ranges)
        )
    cfg.validate()
    out = args.session.out(args.out)  # (before the compute: a refusal loses none)
    result = falsify.search(cfg, system)
    worst = falsify.reproducer(result, cfg, system)
    diagnosis = falsify.diagnose(result, cfg, system)
    falsify.write(result, worst, cfg, out, system, vehicle, diagnosis.to_dict(args.spell))
    g, r = result["gradient"]["best"], result["random"]["best"]
    print(diagnosis.line(args.spell))
    if not (math.isfinite(g) or math.isfinite(r)):
        print(
            f"{cfg.metric} of {system.name}: no finite value found: every searched case diverged "
            f"({result['simulations']:,} simulations each; {vehicle_line(vehicle)})"
        )
    else:
        valid = diagnosis.converges or cfg.metric in ("peak_F_u", "peak_F_r")
        print(
            f"{cfg.metric} of {system.name}: gradient ascent {g:.6g}, random sampling {r:.6g} "
            f"({result['simulations']:,} simulations each; {vehicle_line(vehicle)}; horizon "
            f"{cfg.t_final:g} s, tail window {cfg.tail:g} s)"
            + (
                ""
                if valid
                else "; the loop is not judged to converge: these are what the horizon showed, "
                f"not a worst case of {cfg.metric}"
            )
        )
    print(f"wrote {out}/falsify.json, convergence.png and worst_case.png")
    return 0

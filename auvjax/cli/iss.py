"""``auvjax iss``: the ultimate bound on the position error against the current speed."""

from __future__ import annotations

import argparse
import math

from ._common import (
    add_devices,
    add_out,
    add_vehicle_flags,
    configure_devices,
    gains_of,
    study_inputs,
    system_for,
    warn,
)

NAME = "iss"


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        help="ultimate bound on the position error against the current speed",
        description="Empirical (engine, random initial states and directions), Lyapunov and analytic "
        "ultimate bounds on |(x_e, y_e)| for V_C from 0 to --vc-max, with the loop's stability "
        "diagnosis; exits 1 (iss.json still written) when the loop is not judged to converge.",
    )
    add_vehicle_flags(p, gains=True, rd=True)
    p.add_argument("--vc-max", type=float, default=1.0, help="largest current [m/s] (default: %(default)s)")
    p.add_argument(
        "--t-final",
        type=float,
        help="horizon [s] (default: long enough for the slowest linear mode to decay by e^-12 "
        "before the tail window; a shorter one is warned about)",
    )
    p.add_argument(
        "--tail",
        type=float,
        help="window [s] at the end for the empirical bound (default: 30 s or a period 2 pi / r_d)",
    )
    add_devices(p)
    add_out(p, "results/iss")
    return p


def run(args: argparse.Namespace) -> int:
    from ..studies import iss
    from ..studies.scenarios import vehicle_line

    vehicle, rest = study_inputs(args, theory=NAME)
    cfg = iss.IssConfig(
        gains=gains_of(vehicle, rest),
        r_d=rest.get("r_d", 0.4),
        vc_max=args.vc_max,
        base=vehicle,
        t_final=args.t_final,
        tail=args.tail,
    )
    cfg.validate()
    system = system_for(args)
    configure_devices(args.devices)
    out = args.session.out(args.out)  # (before the compute: a refusal loses none)
    _, _, warning = cfg.chosen()
    if warning:
        warn(warning, args.spell)
    result = iss.iss(cfg, system)
    iss.write(result, out, args.spell)
    last = result.table.iloc[-1]
    s = result.slope
    print(vehicle_line(vehicle))
    print(result.stability.line(args.spell))
    if result.stability.converges:
        print(
            f"V_C = {last['V_C']:g} m/s: empirical {last['empirical_bound']:.4g} m, analytic "
            f"{last['analytic_bound']:.4g} m, Lyapunov {last['lyapunov_bound']:.4g} m; "
            + (
                f"empirical slope {s:.4g} m per m/s"
                if math.isfinite(s)
                else "no empirical slope: fewer than two currents gave a finite tail error"
            )
        )
    else:
        print(
            f"no ultimate bound and no ISS gain: the loop is not judged to converge; found {result.found()}"
        )
    print(
        f"horizon {result.t_final:.4g} s, tail window {result.tail:.4g} s; "
        f"wrote {out}/iss.csv, iss.json and iss.png"
    )
    return 0 if result.stability.converges else 1

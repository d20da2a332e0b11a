"""``auvjax conditions``: Theorem 1's gain conditions for one gain set, with their margins."""

from __future__ import annotations

import argparse
import json

from ..systems.schema import InvalidInput
from ._common import add_vehicle_flags, gains_of, study_inputs

NAME = "conditions"


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        help="check Theorem 1's gain conditions for one gain set",
        description="Evaluate Theorem 1's conditions, each with its margin (positive inside), for "
        "the given vehicle (u_d does not enter them), the loop's stability from its linearisation, and "
        "where the conditions hold for this vehicle. Exits 1 when a condition fails.",
    )
    add_vehicle_flags(p, gains=True, rd=True)
    p.add_argument(
        "--json",
        action="store_true",
        help="print {holds, failed, margins, inputs, vehicle, stability, holds_where} as JSON",
    )
    return p


def run(args: argparse.Namespace) -> int:
    from ..studies import stability
    from ..studies.scenarios import vehicle_line, vehicle_of
    from ..systems import theorem

    vehicle, rest = study_inputs(args, theory=NAME)
    if "k1" not in rest:
        raise InvalidInput("--k1 is required (or a k1 in --spec's [base])")
    if "r_d" not in rest:
        raise InvalidInput("--rd is required (or an r_d in --spec's [base])")
    gains = gains_of(vehicle, rest)
    v = theorem.verdict(gains, rest["r_d"], vehicle_of(vehicle))
    v["vehicle"] = {k: float(x) for k, x in vehicle_of(vehicle)._asdict().items()}
    v["vehicle"]["u_d"] = vehicle.get("u_d", 5.0)  # (u_d does not enter the conditions)
    diagnosis = stability.of_gains(gains, rest["r_d"], vehicle_of(vehicle))
    v["stability"] = diagnosis.to_dict(args.spell)
    v["holds_where"] = stability.remedies(gains, rest["r_d"], vehicle_of(vehicle))
    v["largest_r_d"] = float(theorem.largest_r_d(vehicle_of(vehicle)))
    code = 0 if v["holds"] else 1
    if args.json:
        print(json.dumps(v, indent=2))
        return code
    k = v["inputs"]
    print(
        f"Theorem 1 for k1={k['k1']:g}, k2={k['k2']:g}, k3={k['k3']:g}, k4={k['k4']:g}, r_d={k['r_d']:g}, "
        f"{vehicle_line(vehicle)}:"
    )
    for name, margin in v["margins"].items():
        ok = name not in v["failed"]
        print(f"  {'holds ' if ok else 'FAILS '} {name:<22s} margin {margin:+.6g}")
    print("all conditions hold: the theorem applies" if v["holds"] else f"fails: {', '.join(v['failed'])}")
    if not v["holds"] and diagnosis.converges:  # (else the diagnosis's helps say it)
        print("where they hold: " + "; ".join(v["holds_where"]))
    print(diagnosis.line(args.spell))
    return code

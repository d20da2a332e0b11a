"""``auvjax regions``: where Theorem 1's conditions hold against where the loop converges."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..systems.schema import InvalidInput
from ._common import add_devices, add_out, add_vehicle_flags, configure_devices, study_inputs

NAME = "regions"
#: The spec read when none is given (the repository's, relative to the working directory).
DEFAULT_SPEC = "sweeps/regions.toml"


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        help="maps of where the conditions hold vs where the loop converges",
        description="On the (k1, r_d) and (k1, k2) planes: Theorem 1's conditions, the V2 "
        "certificate, the Hurwitz region and the simulated convergence rate; counterexamples marked.",
    )
    p.add_argument(
        "regions_spec",
        metavar="SPEC",
        nargs="?",
        default=DEFAULT_SPEC,
        help="regions spec (default: %(default)s)",
    )
    add_vehicle_flags(p)
    add_devices(p)
    add_out(p, "results/<spec name>")
    return p


def run(args: argparse.Namespace) -> int:
    from ..studies import regions
    from ..studies.scenarios import vehicle_line

    if args.regions_spec == DEFAULT_SPEC and not Path(DEFAULT_SPEC).is_file():
        raise InvalidInput(
            f"no SPEC given, and the default {DEFAULT_SPEC} is not in the working directory ({Path.cwd()}): "
            "run from the repository's folder, or give a regions spec"
        )
    spec = regions.load(args.regions_spec)
    vehicle, _ = study_inputs(args, keys=(), theory=NAME)
    configure_devices(args.devices)
    out = args.session.out(args.out or Path("results") / spec.name)
    print(vehicle_line(vehicle))
    planes = regions.run_regions(spec, vehicle)
    for plane, df in planes:
        print(f"{plane.name}: {int(df['counterexample'].sum())} counterexample cells")
    areas = regions.write(spec, planes, out, vehicle)
    print(areas.to_string(index=False))
    print(f"wrote {out}/: a PNG and a CSV per plane, and areas.csv")
    return 0

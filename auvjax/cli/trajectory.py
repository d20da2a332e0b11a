"""``auvjax trajectory``: one case of a sweep spec, re-run and drawn."""

from __future__ import annotations

import argparse
from pathlib import Path

from ._common import add_out, configure_devices

NAME = "trajectory"


def add_parser(sub) -> argparse.ArgumentParser:
    from ..studies.budget import MAX_CASES

    p = sub.add_parser(
        NAME,
        help="re-run one case of a sweep spec and draw its trajectory",
        description="Re-run one case of a sweep spec (its controller, stressors, step and dtype) "
        "and write timeseries.csv, case.json (inputs and metrics) and Figures 3-6 of it.",
    )
    p.add_argument("spec", help="sweep spec file")
    p.add_argument("--case", type=int, required=True, help="case index (the results table's 'case')")
    p.add_argument("--every", type=int, help="save every this many steps (default: the spec's traj_every)")
    add_out(p, "results/<spec name>/trajectories/case_N")
    p.add_argument("--max-cases", type=int, default=MAX_CASES, help="as for sweep (default: %(default)s)")
    return p


def run(args: argparse.Namespace) -> int:
    from ..studies import spec as spec_mod
    from ..studies import trajectory

    spec = spec_mod.load(args.spec, max_cases=args.max_cases)
    trajectory.check_request(spec, args.case, args.every)
    configure_devices(1)
    out = args.session.out(args.out or Path("results") / spec.name / "trajectories" / f"case_{args.case}")
    rec = trajectory.write(spec, args.case, out, args.every)
    m = rec["metrics"]
    print(
        f"case {args.case} of {spec.name} ({rec['system']}): status {m['status']}, tail_pos_err "
        f"{m['tail_pos_err']:.4g} m, final_pos_err {m['final_pos_err']:.4g} m, peak_F_u {m['peak_F_u']:.4g} N"
    )
    figures = len(list(out.glob("fig*.png")))
    print(f"wrote {out}/timeseries.csv, case.json and {figures} figures")
    return 0

"""``auvjax reproduce``: the paper's Section 4 simulation and its Figures 3-6."""

from __future__ import annotations

import argparse

from ._common import add_out, add_vehicle_flags, study_inputs, warn

NAME = "reproduce"


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        help="run the paper's Section 4 simulation and draw Figures 3-6",
        description="Run the paper's Section 4 simulation (float64, RK4) and write "
        "timeseries.csv, summary.json and Figures 3-6; any vehicle and reference may be given.",
    )
    add_out(p, "results/paper")
    p.add_argument("--dt", type=float, default=0.01, help="RK4 step [s] (default: %(default)s)")
    p.add_argument("--t-final", type=float, default=30.0, help="horizon [s] (default: %(default)s)")
    p.add_argument(
        "--csv-dt",
        type=float,
        default=0.05,
        help="spacing of the rows of timeseries.csv [s], rounded to whole steps (default: %(default)s)",
    )
    add_vehicle_flags(p, rd=True)
    return p


def run(args: argparse.Namespace) -> int:
    from ..studies import paper
    from ..studies.scenarios import vehicle_line

    vehicle, rest = study_inputs(args, keys=("r_d",), theory=NAME)
    horizon = paper.horizon_mod.PAPER.replace(t_final=args.t_final, dt=args.dt, tail=None)
    cfg = paper.ReproduceConfig({**vehicle, **rest}, horizon=horizon, csv_dt=args.csv_dt)
    cfg.validate()
    out = args.session.out(args.out)
    result = paper.reproduce(cfg)
    if result.warning:
        warn(result.warning, args.spell)
    paper.write(result, out)
    s = result.summary
    settle = s["settling_time_s"]
    print(f"{vehicle_line(vehicle)}, r_d={rest.get('r_d', 0.4):g}")
    print(f"wrote {out}/timeseries.csv, summary.json and 4 figures")
    print(
        f"final position error {s['final_pos_err']:.4g} m, "
        f"max over last {s['tail_window_s']:.3g} s {s['tail_pos_err']:.4g} m, "
        + (
            f"below {s['settling_threshold_m']:g} m after {settle:.2f} s"
            if settle is not None
            else f"never below {s['settling_threshold_m']:g} m"
        )
        + f"; peak |F_u| {s['peak_abs_F_u']:.1f} N, |F_r| {s['peak_abs_F_r']:.1f} N m"
    )
    return 0

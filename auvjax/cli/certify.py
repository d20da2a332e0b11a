"""``auvjax certify``: a guaranteed bound on the position error over a box of initial errors and a
set of currents, checked against sampled and searched trajectories."""

from __future__ import annotations

import argparse
import json
import math

from ..systems.schema import InvalidInput
from ._common import add_out, add_seed, add_vehicle_flags, finite, gains_of, study_inputs, warn

NAME = "certify"


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        help="a guaranteed bound on the position error over a box of initial errors and currents",
        description="Certify, for the paper's nominal loop integrated by RK4 at --dt, an upper bound on "
        "|(x_e, y_e)| at every step for every trajectory starting in the box |x_e|, |y_e| <= --pos-box, "
        "|psi_e| <= --psi-box, |u_e|, |v - v_d|, |r_e| <= --vel-box (around the reference u_d, v_d(0) = 0, "
        "r_d) under every constant current of speed in [0, --vc-max] and direction in "
        "[--beta-min, --beta-max]. Exact in the box and the current (the loop is linear in them given "
        "the heading), the heading box partitioned with a first-order remainder. Checks the tube "
        "against sampled trajectories and a gradient search, and compares it with Theorem 1's "
        "Lyapunov bound across V_C.",
    )
    p.add_argument(
        "--vc-max", type=float, default=0.2, help="largest current speed V [m/s] (default: %(default)s)"
    )
    p.add_argument("--beta-min", type=float, default=0.0, help="current direction from [rad] (default: 0)")
    p.add_argument(
        "--beta-max",
        type=float,
        default=2 * math.pi,
        help="current direction to [rad] (default: 2 pi, every direction)",
    )
    p.add_argument(
        "--psi-d0",
        type=float,
        help="the reference's initial heading [rad] (the current's direction is absolute; default: "
        "the spec's [base] psi_d0, else pi/6, the paper's)",
    )
    p.add_argument("--pos-box", type=float, default=0.5, help="|x_e|, |y_e| <= A [m] (default: %(default)s)")
    p.add_argument("--psi-box", type=float, default=0.2, help="|psi_e| <= P [rad] (default: %(default)s)")
    p.add_argument(
        "--vel-box",
        type=float,
        default=0.2,
        help="|u_e|, |v - v_d| [m/s], |r_e| [rad/s] <= W (default: %(default)s)",
    )
    p.add_argument(
        "--t-final", type=float, default=None, help="horizon [s] (default: long enough for an ultimate bound)"
    )
    p.add_argument(
        "--tail",
        type=float,
        default=None,
        help="the ultimate bound's window [s] (default: chosen with --t-final)",
    )
    p.add_argument("--dt", type=float, default=0.02, help="RK4 step [s] (default: %(default)s)")
    p.add_argument(
        "--partitions",
        type=int,
        nargs="+",
        default=[8],
        metavar="N",
        help="heading cells: N (N x N) or NPSI NR (default: 8)",
    )
    p.add_argument("--directions", type=int, default=64, help="support directions (default: %(default)s)")
    p.add_argument(
        "--basis",
        default="modal",
        help="deviation bound's basis: modal, modal-box or identity (default: %(default)s)",
    )
    p.add_argument(
        "--samples",
        type=int,
        default=2000,
        help="sampled trajectories checked, corners first (default: %(default)s)",
    )
    p.add_argument("--restarts", type=int, default=8, help="gradient search restarts (default: %(default)s)")
    p.add_argument(
        "--search-steps", type=int, default=40, help="gradient search steps (default: %(default)s)"
    )
    p.add_argument(
        "--sandwich",
        default=None,
        help="comma-separated speeds for sandwich.png ('' for none; default: 0.25, 0.5, 1, 2.5, 5 x vc-max)",
    )
    add_seed(p, "(default: %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar over the tube's cells")
    add_vehicle_flags(p, gains=True, rd=True)
    add_out(p, "results/certify")
    return p


def _speeds(text: str | None) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        return tuple(float(x) for x in text.split(",") if x.strip()) if text.strip() else ()
    except ValueError:
        raise InvalidInput(f"--sandwich takes comma-separated speeds in m/s (or ''), got {text!r}") from None


def configs(args: argparse.Namespace):
    """``(the tube's configuration, the checks, the vehicle, what the horizon misses)``."""
    from ..sim.config import Horizon
    from ..studies import certify, iss
    from ..studies import spec as spec_mod
    from ..studies.scenarios import vehicle_of
    from ..systems.inputs import COMMON

    vehicle, rest = study_inputs(args, theory=NAME)
    psi_d0 = args.psi_d0
    if getattr(args, "spec", None):
        spec = spec_mod.load(args.spec)
        certify.nominal_only(spec, args.spec)
        certify.honoured(dict(spec.base), args.spec)
        if psi_d0 is None:
            psi_d0 = spec.base.get("psi_d0")
    if psi_d0 is None:
        psi_d0 = COMMON.default("psi_d0")
    finite("--psi-d0", psi_d0)
    if len(args.partitions) not in (1, 2):
        raise InvalidInput(
            f"--partitions takes one or two integers (psi_e and r_e cells), got {len(args.partitions)}"
        )
    r_d = float(rest.get("r_d", 0.4))
    if not r_d > 0:
        raise InvalidInput(f"--rd must be > 0 rad/s (the controller divides by r_d), got {r_d:g}")
    v = vehicle_of(vehicle)
    gains = gains_of(vehicle, rest)
    t_final, tail, short = iss.horizon(gains, r_d, v, args.t_final, args.tail)
    cfg = certify.CertifyConfig(
        gains=gains,
        r_d=r_d,
        vehicle=v,
        u_d=float(vehicle.get("u_d", 5.0)),
        psi_d0=float(psi_d0),
        vc_max=args.vc_max,
        beta_min=args.beta_min,
        beta_max=args.beta_max,
        pos_box=args.pos_box,
        psi_box=args.psi_box,
        vel_box=args.vel_box,
        horizon=Horizon(float(t_final), args.dt, float(tail)),
        partitions=(args.partitions[0], args.partitions[-1]),
        directions=args.directions,
        basis=args.basis,
    )
    cfg.validate()
    checks = certify.Checks(args.samples, args.restarts, args.search_steps, _speeds(args.sandwich), args.seed)
    checks.validate(cfg)
    return cfg, checks, vehicle, short


def run(args: argparse.Namespace) -> int:
    from ..studies import certify
    from ..studies.scenarios import vehicle_line

    cfg, checks, vehicle, short = configs(args)
    out = args.session.out(args.out)
    if short:  # the tail may still hold a transient: its bound is not an ultimate one
        warn(short.replace("empirical bound", "ultimate bound"), args.spell)
    print(
        f"certify: {cfg.partitions[0]} x {cfg.partitions[1]} heading cells, {cfg.steps[0]:,} RK4 steps of "
        f"{cfg.steps[1]:g} s, V_C <= {cfg.vc_max:g} m/s; {vehicle_line(vehicle)}",
        flush=True,
    )

    def keep(record):  # the tube is kept even if the checks after it are interrupted
        pending = "the sampled check, the search and the sandwich had not finished"
        (out / "certify.json").write_text(json.dumps({**record, "checks": pending}, indent=2) + "\n")

    result = certify.certify(cfg, checks, keep, progress=not args.no_progress)
    written = certify.write(result, cfg, checks, out, vehicle)
    rec, tb, found = result["record"], result["tube"], result["found"]
    diagnosis = result["stability"]
    print(diagnosis.line(args.spell))
    if rec["ultimate_bound"] is not None:
        print(
            f"ultimate bound from t = {cfg.t_final - cfg.tail:.3g} s on, for ever: certified "
            f"{rec['ultimate_bound']:.6g} m, "
            f"worst found {found['worst']:.6g} m (ratio {rec['ratio_to_found']:.3f}), "
            f"Lyapunov {rec['lyapunov_bound']:.6g} m, "
            f"analytic {rec['analytic_bound']:.6g} m; {found['samples']:,} samples inside the tube: "
            f"{'yes' if rec['samples_inside'] else 'NO'}; tube in {tb.seconds:.1f} s"
        )
    else:
        print(
            f"no ultimate bound: the loop is not judged to converge; the tube bounds |(x_e, y_e)| on "
            f"[0, {cfg.t_final:g}] s only (its largest value over the last {cfg.tail:.3g} s: "
            f"{rec['tail_max_of_tube']:.6g} m; worst found there {found['worst']:.6g} m; samples inside: "
            f"{'yes' if rec['samples_inside'] else 'NO'}); tube in {tb.seconds:.1f} s"
        )
    for row in rec["sandwich"]:  # the relations as found (a short horizon's tail may exceed Lyapunov's)
        first = "<=" if row["found"] <= row["certified"] else ">"
        second = "<=" if row["certified"] <= row["lyapunov"] else ">"
        print(
            f"  V_C = {row['V_C']:g}: found {row['found']:.4g} {first} certified {row['certified']:.4g} "
            f"{second} Lyapunov {row['lyapunov']:.4g} m (analytic {row['analytic']:.4g})"
        )
    print(f"wrote {out}/{', '.join(written[:-1])} and {written[-1]}")
    if not rec["samples_inside"]:
        warn("a sampled trajectory left the certified tube: the certificate is wrong (please report it)")
    return 0 if diagnosis.converges and rec["samples_inside"] else 1

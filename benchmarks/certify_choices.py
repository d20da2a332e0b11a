"""What each choice of `auvjax certify` buys: the tube's ultimate bound against the worst case found
(corner and random samples, then gradient ascent), per basis, partition, horizon, box size,
current speed and step, with the tube's wall time, in one run on this machine.

Writes results/certify/choices.csv and choices.md. Run: .venv/bin/python benchmarks/certify_choices.py
"""

import dataclasses
import time
from pathlib import Path

import jax
import numpy as np
import pandas as pd

from auvjax.studies import certify as ct
from auvjax.studies.bench import machine

jax.config.update("jax_enable_x64", True)

BASE = ct.CertifyConfig()  # the paper's gains, V_C <= 0.2, A = 0.5, P = 0.2, W = 0.2, 80 s, tail 30 s
ROWS = [
    ("partitions", dict(partitions=(1, 1))),
    ("partitions", dict(partitions=(2, 2))),
    ("partitions", dict(partitions=(4, 4))),
    ("partitions", dict(partitions=(8, 8))),
    ("partitions", dict(partitions=(16, 16))),
    ("basis", dict(basis="modal-box")),
    ("basis", dict(basis="identity")),
    ("horizon", dict(t_final=20.0, tail=10.0)),
    ("horizon", dict(t_final=40.0, tail=16.0)),
    ("horizon", dict(t_final=160.0, tail=30.0)),
    ("step", dict(dt=0.01)),
    ("step", dict(dt=0.05)),
    ("heading box", dict(psi_box=0.5)),
    ("heading box", dict(psi_box=1.0)),
    ("heading box", dict(psi_box=1.0, partitions=(16, 16))),
    ("heading box", dict(psi_box=2.0, partitions=(16, 16))),
    ("position box", dict(pos_box=2.0)),
    ("position box", dict(pos_box=10.0)),
    ("velocity box", dict(vel_box=0.5)),
    ("velocity box", dict(vel_box=1.0)),
    ("velocity box", dict(vel_box=1.0, partitions=(16, 16))),
    ("current", dict(vc_max=0.5)),
    ("current", dict(vc_max=1.0)),
    ("current", dict(vc_max=2.0)),
    ("current", dict(vc_max=1.0, beta_min=0.0, beta_max=1.0)),
]


def configured(kw: dict) -> ct.CertifyConfig:
    """BASE with the settings of a row (a horizon's fields go into its horizon)."""
    horizon = {k: kw[k] for k in ("t_final", "dt", "tail") if k in kw}
    rest = {k: v for k, v in kw.items() if k not in horizon}
    return dataclasses.replace(BASE, horizon=BASE.horizon.replace(**horizon), **rest)


def main() -> None:
    found_cache = {}
    rows = []
    for what, kw in ROWS:
        cfg = configured(kw)
        tb = ct.tube(cfg)
        key = dataclasses.replace(cfg, partitions=(1, 1), basis="modal", directions=64)
        if key not in found_cache:
            t0 = time.perf_counter()
            found = ct.worst_found(cfg, samples=2000, restarts=8, steps=40)
            found_cache[key] = (found, time.perf_counter() - t0)
        found, found_s = found_cache[key]
        tail = np.arange(len(tb.t)) >= ct.tail_start(cfg.t_final, cfg.tail, cfg.steps[1])
        lyap, analytic = ct.reference_bounds(cfg, cfg.vc_max)
        ult = tb.ultimate(cfg.tail)
        rows.append(
            {
                "choice": what,
                "setting": ", ".join(f"{k}={v}" for k, v in kw.items()),
                "certified": ult,
                "found": found["worst"],
                "ratio": ult / found["worst"],
                "lyapunov": float(lyap),
                "analytic": float(analytic),
                "remainder_share": float(tb.deviation[tail].max() / ult),
                "inside": bool(np.all(found["peaks"] <= tb.bound)),
                "cells": tb.cells,
                "steps": cfg.steps[0],
                "tube_s": tb.seconds,
                "search_s": found_s,
            }
        )
        print(rows[-1], flush=True)
    df = pd.DataFrame(rows)
    out = Path("results/certify")
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "choices.csv", index=False, float_format="%.6g")
    head = (
        f"# auvjax certify: what each choice buys\n\nMachine: {machine()}\n\n"
        f"Base: the paper's gains, V_C <= {BASE.vc_max} m/s (every direction), A = {BASE.pos_box} m, "
        f"P = {BASE.psi_box} rad, W = {BASE.vel_box}, horizon {BASE.t_final:g} s, tail {BASE.tail:g} s, "
        f"dt = {BASE.dt} s, 8 x 8 heading cells, modal basis; each row changes what it names. "
        "`found`: the largest tail value over 2,000 engine trajectories (box corners first) and 40 "
        "steps of gradient ascent from the best 8 (a lower bound on the true worst case); `ratio`: "
        "certified / found; `remainder_share`: the heading remainder's part of the bound over the "
        "tail; `inside`: every sampled trajectory inside the tube at every step. Times in seconds.\n\n"
    )
    (out / "choices.md").write_text(head + markdown(df) + "\n")


def markdown(df: pd.DataFrame) -> str:
    def cell(v):
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


if __name__ == "__main__":
    main()

"""REMUS 100 trajectory-steps per second per core (issue 28, "Speed and truth"): auvjax's engine
against a NumPy batch of the same model and against PythonVehicleSimulator's own per-vehicle loop,
all in one run on one core.

    .venv/bin/python benchmarks/remus_speed.py --pvs /tmp/pvs --out /tmp/remus_speed.json

What is timed (each a trajectory-step: one case advanced by one step of its integrator):

- ``engine``: ``auvjax.run`` of ``Actuated(law)`` (the paper's law or ILOS through the allocation
  and the depth autopilot, REMUS 100 in 6-DOF, the reference and the metrics), RK4 at dt 0.02 s,
  float32 and float64, one chunk of all cases. Run twice; the second run is timed (its kernel is
  already compiled), the first run's extra time is reported as ``compile_s``.
- ``jax-plant``: the plant alone, ``remus100.vector_field`` on the whole batch state-major
  (``(15, N)``, as the engine hands it over) under an RK4 ``lax.scan`` at fixed commands, jitted:
  the like-for-like of the NumPy batch, and what the loop's controller and metrics cost on top.
  With ``--experiments`` (and ``--baseline REV``), the same for ``remus100.py`` as it was at git
  revision ``REV`` and for the NumPy peer's forms traced by JAX (``fused``), by a substitution
  local to this process; and the engine with the baseline plant, and with the plant's parameters
  known at trace time (``known``: ``Actuated.rhs`` turns them into arrays of the run's dtype,
  which makes them traced values; the substitution hands the plant its Python floats instead).
- ``numpy-batch``: ``auvjax/studies/numpy_remus.py``'s vectorised vector field under RK4, same dt, same
  number of cases, fixed commands, float64.
- ``pvs``: PythonVehicleSimulator's ``remus100.dynamics`` and ``gnc.attitudeEuler`` in a Python
  loop, one vehicle, forward Euler at 0.02 s, as his ``mainLoop.simulate`` steps it (without its
  storage, whose ``np.vstack`` per step makes a long run quadratic), with his step inputs and with
  his depth-and-heading autopilot; and his ``simulate`` itself over a shorter run. Needs
  ``--pvs PATH``, a checkout or ``git archive`` of his repository at c717e07 (none of his code is
  in this repository); skipped without it.

Per core: unless ``--all-cores``, the process pins itself to one CPU before JAX or NumPy start
(``sched_setaffinity``) and JAX gets one host device (``--xla_force_host_platform_device_count=1``),
so every figure is one core's. Each figure is timed by the wall clock and by the process's CPU
time (``time.process_time``): on a shared machine the second is the steadier. Ratios are against
the faster of the PVS step-input loop's two timings in the same run (at its start and at its end),
by each clock. The engine's figures for each dtype run in a child process of their own (float32
then float64 through the engine in one process failed to lower once; docs/remus_speed.md).
Figures and their reading: docs/remus_speed.md.
"""

from __future__ import annotations

import argparse
import os
import sys

ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
ap.add_argument("--pvs", default=None, help="PythonVehicleSimulator at c717e07 (PVS skipped without it)")
ap.add_argument("--out", default=None, help="write the results as JSON here")
ap.add_argument("--cases", type=int, nargs="+", default=[4096, 16384])
ap.add_argument("--laws", nargs="+", default=["paper", "ilos"], choices=["paper", "ilos"])
ap.add_argument("--dtypes", nargs="+", default=["float32", "float64"], choices=["float32", "float64"])
ap.add_argument("--t-final", type=float, default=20.0, help="horizon [s] of engine and plant (1,000 steps)")
ap.add_argument("--numpy-steps", type=int, default=25, help="RK4 steps of the NumPy batch")
ap.add_argument("--pvs-steps", type=int, default=20000, help="steps of PVS's loop")
ap.add_argument("--pvs-simulate-steps", type=int, default=3000, help="steps of PVS's own simulate()")
ap.add_argument("--repeats", type=int, default=2, help="timed repeats per engine/plant figure (best kept)")
ap.add_argument("--experiments", action="store_true", help="also time the baseline, fused and known variants")
ap.add_argument("--baseline", default=None, help="git revision whose remus100.py is the baseline variant")
ap.add_argument("--all-cores", action="store_true", help="do not pin to one core (figures then per process)")
ap.add_argument("--engine-only", action="store_true", help=argparse.SUPPRESS)  # the per-dtype child
args = ap.parse_args()

if not args.all_cores:
    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = (flags + " --xla_force_host_platform_device_count=1").strip()
    for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(v, "1")

import contextlib  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import types  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import auvjax  # noqa: E402
from auvjax import SimConfig  # noqa: E402
from auvjax.studies import numpy_remus  # noqa: E402
from auvjax.studies.remus_bench import best_of, engine_cases, load_pvs, plant_cases  # noqa: E402
from auvjax.systems import actuated, ilos, remus100, yang_li  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

DT = 0.02
LAWS = {"paper": yang_li.CONTROLLER, "ilos": ilos.CONTROLLER}


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _git_state() -> dict:
    """The commit timed and the files changed beside it (the working tree is what runs)."""

    def git(*a):
        return subprocess.run(["git", "-C", str(ROOT), *a], capture_output=True, text=True).stdout.strip()

    return {
        "head": git("rev-parse", "--short", "HEAD"),
        "changed": git("status", "--porcelain", "-uno").splitlines(),
    }


# ---------------------------------------------------------------------------------------------
# variants, substituted in this process only (auvjax is not edited)


def _baseline_module():
    """``auvjax/systems/remus100.py`` as it was at ``--baseline`` (git), loaded beside the current one."""
    src = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{args.baseline}:auvjax/systems/remus100.py"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    mod = types.ModuleType("auvjax.systems._remus100_baseline")
    mod.__package__ = "auvjax.systems"
    exec(compile(src, f"remus100.py@{args.baseline}", "exec"), mod.__dict__)  # noqa: S102
    return mod


BASELINE = _baseline_module() if args.baseline else None


def fused_field(state, command, current, params=None):
    """The NumPy peer's forms traced by JAX (``auvjax/studies/numpy_remus.py`` with ``xp=jax.numpy``):
    Coriolis as cross products, the kinematics and ``M^-1`` written out, every operation
    elementwise over the cases; the default parameters only."""
    return numpy_remus.vector_field(state, command, current, xp=jnp)


_FIELD = remus100.vector_field


def known_field(state, command, current, params=None):
    """auvjax's field with the plant's parameters as Python floats (known at trace time)."""
    return _FIELD(state, command, current, actuated.REMUS100.params)


#: auvjax's field as it is; as at --baseline; the NumPy peer's forms; with the parameters known.
VARIANTS = ("auvjax", "baseline", "fused", "known")
PLANT_VARIANTS = ("auvjax", "baseline", "fused")
ENGINE_VARIANTS = ("auvjax", "baseline", "known")


def _field_of(variant: str):
    if variant == "baseline":
        return BASELINE.vector_field
    return {"auvjax": _FIELD, "fused": fused_field, "known": known_field}[variant]


@contextlib.contextmanager
def variant_of_remus(variant: str):
    """remus100's field as ``variant`` for the duration (this process only; auvjax is not edited)."""
    remus100.vector_field = _field_of(variant)
    try:
        yield
    finally:
        remus100.vector_field = _FIELD


def _suffix(variant: str) -> str:
    return "" if variant == "auvjax" else "-" + variant


# ---------------------------------------------------------------------------------------------
# cases


# (engine_cases and plant_cases: auvjax.studies.remus_bench's, which `auvjax bench --plant
# remus100` times too)


# ---------------------------------------------------------------------------------------------
# the timed pieces


def time_engine(law: str, n: int, dtype: str, variant: str = "auvjax") -> dict:
    plant = actuated.REMUS100
    if variant != "auvjax":  # a different plant object, so that the engine's kernel cache compiles anew
        plant = dataclasses.replace(plant, name="remus100" + _suffix(variant))
    system = actuated.Actuated(LAWS[law], plant)
    sim = SimConfig(t_final=args.t_final, dt=DT, dtype=dtype, tail=args.t_final / 2)
    cases = engine_cases(n)
    with variant_of_remus(variant):
        t = time.perf_counter()
        table, info = auvjax.run(cases, {}, sim, system, chunk=n)
        first = time.perf_counter() - t
        holder = {}

        def again():
            holder["r"] = auvjax.run(cases, {}, sim, system, chunk=n)

        wall, cpu = best_of(again, args.repeats)
    table, info = holder["r"]
    steps = n * info.n_steps
    return {
        "kind": "engine" + _suffix(variant),
        "system": system.name,
        "law": law,
        "dtype": dtype,
        "cases": n,
        "n_steps": info.n_steps,
        "devices": info.devices,
        "wall_s": wall,
        "cpu_s": cpu,
        "compile_s": max(first - wall, 0.0),
        "steps_per_s": steps / wall,
        "steps_per_cpu_s": steps / cpu,
        "finite_share": float(np.isfinite(table["final_pos_err"]).mean()),
        "median_final_pos_err_m": float(np.nanmedian(table["final_pos_err"])),
    }


def plant_kernel(n_steps: int, variant: str):
    """RK4 over ``n_steps`` at fixed commands, the whole batch components first ``(15, N)``
    through ``variant``'s field in one call per stage (as the engine calls it)."""
    f = _field_of(variant)

    def run(s, c, v, dt):
        def step(x, _):
            k1 = f(x, c, v)
            k2 = f(x + 0.5 * dt * k1, c, v)
            k3 = f(x + 0.5 * dt * k2, c, v)
            k4 = f(x + dt * k3, c, v)
            return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None

        return jax.lax.scan(step, s, None, length=n_steps)[0]

    return jax.jit(run)


def time_plant(n: int, dtype: str, variant: str = "auvjax") -> dict:
    n_steps = int(round(args.t_final / DT))
    ctx = jax.enable_x64(True) if dtype == "float64" else contextlib.nullcontext()
    with ctx:
        s, c, v = [jnp.asarray(a.T, dtype) for a in plant_cases(n)]
        dt = jnp.asarray(DT, dtype)
        run = plant_kernel(n_steps, variant)
        t = time.perf_counter()
        compiled = run.lower(s, c, v, dt).compile()
        compile_s = time.perf_counter() - t
        try:
            cost = compiled.cost_analysis()
            cost = cost[0] if isinstance(cost, list | tuple) else cost
            flops = float(cost.get("flops", float("nan")))
            transcendentals = float(cost.get("transcendentals", float("nan")))
        except Exception:  # noqa: BLE001 - the cost model is optional
            flops = transcendentals = float("nan")
        out = compiled(s, c, v, dt)
        out.block_until_ready()
        assert bool(jnp.isfinite(out).all()), "the plant went non-finite"
        wall, cpu = best_of(lambda: compiled(s, c, v, dt).block_until_ready(), args.repeats)
        final = np.asarray(out.T, np.float64)
    per = n * n_steps
    what = {
        "auvjax": "remus100.vector_field",
        "baseline": f"remus100.vector_field at {args.baseline}",
        "fused": "auvjax/studies/numpy_remus.py's forms under jax.jit",
    }[variant]
    row = {
        "kind": "jax-plant" + _suffix(variant),
        "system": what + ", the batch components first, fixed commands",
        "dtype": dtype,
        "cases": n,
        "n_steps": n_steps,
        "wall_s": wall,
        "cpu_s": cpu,
        "compile_s": compile_s,
        "steps_per_s": per / wall,
        "steps_per_cpu_s": per / cpu,
        # XLA's cost model counts the scan's body once: per case, that is one RK4 step's count
        "xla_flops_per_step": flops / n if math.isfinite(flops) else None,
        "xla_transcendentals_per_step": transcendentals / n if math.isfinite(transcendentals) else None,
    }
    PLANT_FINALS[(dtype, n, variant)] = final
    ref = PLANT_FINALS.get((dtype, n, "auvjax"))
    if ref is not None and variant != "auvjax":  # the same trajectories, to the dtype's rounding
        scale = np.abs(ref).max(axis=0, keepdims=True)
        floor = np.maximum(1e-6 * scale, 1e-12)  # components that stay zero: absolute
        row["max_rel_diff_vs_auvjax"] = float((np.abs(final - ref) / np.maximum(np.abs(ref), floor)).max())
        row["max_diff_over_scale_vs_auvjax"] = float((np.abs(final - ref) / np.maximum(scale, 1e-300)).max())
    return row


PLANT_FINALS: dict = {}


def time_numpy(n: int) -> dict:
    s, c, v = plant_cases(n)
    s, c, v = s.T.copy(), c.T.copy(), v.T.copy()
    numpy_remus.rk4(s, c, v, DT, 1)  # warm
    out = {}

    def go():
        out["s"] = numpy_remus.rk4(s, c, v, DT, args.numpy_steps)

    wall, cpu = best_of(go, args.repeats)
    assert np.isfinite(out["s"]).all()
    return {
        "kind": "numpy-batch",
        "system": "auvjax/studies/numpy_remus.py, vectorised over cases, fixed commands",
        "dtype": "float64",
        "cases": n,
        "n_steps": args.numpy_steps,
        "wall_s": wall,
        "cpu_s": cpu,
        "steps_per_s": n * args.numpy_steps / wall,
        "steps_per_cpu_s": n * args.numpy_steps / cpu,
    }


def time_pvs(path: str, end: bool = False) -> list[dict]:
    """His loop with step inputs and with his autopilot, then his ``simulate``; ``end``: the
    step-input loop only (the run's second measurement)."""
    gnc, mod, main_loop = load_pvs(path)
    commit = None
    with contextlib.suppress(Exception):
        commit = subprocess.run(
            ["git", "-C", str(path), "rev-parse", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    rows = []
    setups = {
        "stepInput": lambda: mod.remus100("stepInput", 0, 0, 1525, 0.5, 30),
        "depthHeadingAutopilot": lambda: mod.remus100("depthHeadingAutopilot", 30, 50, 1525, 0.5, 170),
    }
    if end:
        setups.pop("depthHeadingAutopilot")
    for mode, make in setups.items():
        veh = make()
        eta = np.zeros(6)
        nu = veh.nu.copy()
        u_actual = veh.u_actual.copy()
        n_steps = args.pvs_steps
        t0, c0 = time.perf_counter(), time.process_time()
        for i in range(n_steps):
            t = i * DT
            if mode == "stepInput":
                u_control = veh.stepInput(t)
            else:
                u_control = veh.depthHeadingAutopilot(eta, nu, DT)
            nu, u_actual = veh.dynamics(eta, nu, u_actual, u_control, DT)
            eta = gnc.attitudeEuler(eta, nu, DT)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        assert np.isfinite(eta).all() and np.isfinite(nu).all()
        rows.append(
            {
                "kind": "pvs-loop",
                "system": f"PythonVehicleSimulator remus100 ({mode}), dynamics + attitudeEuler, Python loop"
                + (", again at the end" if end else ""),
                "dtype": "float64",
                "cases": 1,
                "n_steps": n_steps,
                "wall_s": wall,
                "cpu_s": cpu,
                "steps_per_s": n_steps / wall,
                "steps_per_cpu_s": n_steps / cpu,
                "pvs_commit": commit,
            }
        )
    if end:
        return rows
    veh = setups["stepInput"]()
    n_steps = args.pvs_simulate_steps
    t0, c0 = time.perf_counter(), time.process_time()
    main_loop.simulate(n_steps, DT, veh)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    rows.append(
        {
            "kind": "pvs-simulate",
            "system": "PythonVehicleSimulator mainLoop.simulate (stepInput), with its per-step storage",
            "dtype": "float64",
            "cases": 1,
            "n_steps": n_steps + 1,
            "wall_s": wall,
            "cpu_s": cpu,
            "steps_per_s": (n_steps + 1) / wall,
            "steps_per_cpu_s": (n_steps + 1) / cpu,
            "pvs_commit": commit,
        }
    )
    return rows


def main() -> None:
    cores = sorted(os.sched_getaffinity(0))
    meta = {
        "cpu": cpu_model(),
        "cores_used": len(cores),
        "affinity": cores,
        "jax_devices": [str(d) for d in jax.devices()],
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": np.__version__,
        "dt": DT,
        "t_final": args.t_final,
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "load_average_start": os.getloadavg(),
        "git": _git_state(),
        "baseline": args.baseline,
    }
    if not args.engine_only:
        print(json.dumps(meta, indent=1), flush=True)
    rows = []

    def note(r):
        rows.append(r)
        extra = f", compile {r['compile_s']:.1f} s" if "compile_s" in r else ""
        print(
            f"{r['kind']:<14} {r.get('law', ''):<6} {r['dtype']:<8} {r['cases']:>6} cases"
            f" x {r['n_steps']:>5} steps: {r['steps_per_s']:>12,.0f} steps/s ({r['wall_s']:.2f} s{extra}),"
            f" {r['steps_per_cpu_s']:>12,.0f} per CPU-s",
            flush=True,
        )

    experiments = args.experiments
    plant_variants = [v for v in PLANT_VARIANTS if experiments and (v != "baseline" or BASELINE)] or [
        "auvjax"
    ]
    engine_variants = [v for v in ENGINE_VARIANTS if experiments and (v != "baseline" or BASELINE)] or [
        "auvjax"
    ]
    if args.engine_only:
        for k, law in enumerate(args.laws):  # the variants under the first law only
            for n in args.cases:
                for variant in engine_variants if k == 0 else ["auvjax"]:
                    note(time_engine(law, n, args.dtypes[0], variant))
        Path(args.out).write_text(json.dumps(rows) + "\n")
        return
    if args.pvs:
        for r in time_pvs(args.pvs):
            note(r)
    else:
        print("no --pvs: PythonVehicleSimulator's loop skipped", flush=True)
    for n in args.cases:
        note(time_numpy(n))
    for dtype in args.dtypes:
        for n in args.cases:
            for variant in plant_variants:
                note(time_plant(n, dtype, variant))
    for dtype in args.dtypes:
        # one process per dtype: running Actuated through the engine in float32 and then in float64
        # in one process fails to lower (a float32 mass matrix inside the float64 trace)
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "engine.json"
            cmd = [sys.executable, __file__, "--engine-only", "--dtypes", dtype, "--out", str(out)]
            cmd += ["--cases", *map(str, args.cases), "--laws", *args.laws, "--t-final", str(args.t_final)]
            cmd += ["--repeats", str(args.repeats)] + (["--experiments"] if args.experiments else [])
            cmd += ["--baseline", args.baseline] if args.baseline else []
            cmd += ["--all-cores"] if args.all_cores else []
            subprocess.run(cmd, check=True)
            rows.extend(json.loads(out.read_text()))
    if args.pvs:  # again at the end: the machine's load may have changed meanwhile
        for r in time_pvs(args.pvs, end=True):
            note(r)

    meta["load_average_end"] = os.getloadavg()
    loops = [r for r in rows if r["kind"] == "pvs-loop" and "stepInput" in r["system"]]
    # the faster of the two step-input loops: the harder baseline (by wall clock and by CPU time)
    ref = max(r["steps_per_s"] for r in loops) if loops else None
    ref_cpu = max(r["steps_per_cpu_s"] for r in loops) if loops else None
    meta["pvs_reference_steps_per_s"] = ref
    meta["pvs_reference_steps_per_cpu_s"] = ref_cpu
    per_core = meta["cores_used"]
    for r in rows:
        r["steps_per_s_per_core"] = r["steps_per_s"] / (1 if r["cases"] == 1 else per_core)
        r["ratio_to_pvs"] = r["steps_per_s_per_core"] / ref if ref else None
        r["ratio_to_pvs_cpu"] = r["steps_per_cpu_s"] / ref_cpu if ref_cpu and per_core == 1 else None
    if ref:
        print("\nratio to PVS's step-input loop (per core; wall clock, CPU time):")
        for r in rows:
            what = f"{r['kind']:<16} {r.get('law', ''):<6} {r['dtype']:<8} {r['cases']:>6}"
            cpu = f"{r['ratio_to_pvs_cpu']:8.1f}x" if r["ratio_to_pvs_cpu"] else ""
            print(f"  {what}: {r['ratio_to_pvs']:8.1f}x {cpu}")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

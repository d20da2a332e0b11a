"""XLA's compiler options for the engine's kernels, and when a kernel compiles light.

A sweep's own kernel is compiled once and runs many chunks: it gets XLA's full optimisation and
copy insertion with region analysis (off by default on a CPU; without it the RK4 stage loop
copied its carry into and out of every trip). A kernel that runs few case-steps once (the accuracy
guard's reruns of its sample, saved trajectories) costs more to compile than to run on a CPU, and
it compiles beside a sweep's chunks, so the CPU it takes is what counts: it is compiled with the
older loop emitters in one LLVM module, and the guard's also without LLVM's optimisation. The
measurements behind each choice are in the performance page of the docs.
"""

from __future__ import annotations

#: Every kernel: copy insertion with region analysis (it changes only which buffers alias: the
#: same bits).
KERNEL_COMPILE = {"xla_cpu_copy_insertion_use_region_analysis": True}
#: A kernel of few case-steps (saved trajectories): the loop emitters in one LLVM module. A
#: sweep's own rows never use it, so that they do not depend on the chunk size.
LIGHT_COMPILE = {
    **KERNEL_COMPILE,
    "xla_cpu_use_fusion_emitters": False,
    "xla_cpu_parallel_codegen_split_count": 1,
}
#: The accuracy guard's reruns: :data:`LIGHT_COMPILE` without LLVM's optimisation. Its rows are
#: not the same bits as an optimised kernel's (other multiply-add contractions move them by about
#: 1e-13 relative; with per-step noise a float32 draw can differ in its last bit, which moves a
#: float64 run's metrics by up to about 6e-8 relative), far below anything the guard judges.
GUARD_COMPILE = {**LIGHT_COMPILE, "xla_backend_optimization_level": 0}
#: Cases times steps up to which a light compilation is used where it is asked for (beyond, the
#: unoptimised kernel's slower run costs more than its compilation saves).
LIGHT_MAX_CASE_STEPS = 1 << 21


def light(devices: list, case_steps: int) -> bool:
    """Whether a kernel of ``case_steps`` cases times steps on ``devices`` compiles light: few
    case-steps, on CPUs only."""
    return case_steps <= LIGHT_MAX_CASE_STEPS and all(d.platform == "cpu" for d in devices)

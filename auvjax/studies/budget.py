"""Runs that would not fit or would not end: estimated before any compute and refused with the
estimate and what to do instead."""

from __future__ import annotations

import os

from ..sim.config import MAX_STEPS_PER_CASE  # (every run's settings refuse more: SimConfig.validate)
from ..systems.schema import InvalidInput

#: Default of ``--max-cases``: a sweep with more cases is refused before they are enumerated.
MAX_CASES = 50_000_000
#: A sweep with more trajectory-steps than this is refused (about a month at 50 M steps/s).
MAX_TOTAL_STEPS = 1e14
#: Share of the machine's memory that one output held in memory may take.
MEMORY_SHARE = 0.5


def physical_memory() -> int:
    """This machine's memory [bytes] (0 if unknown)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 0


def size(n_bytes: float) -> str:
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n_bytes >= scale:
            return f"{n_bytes / scale:.3g} {unit}"
    return f"{n_bytes / 1e3:.3g} kB"


def check_memory(what: str, n_bytes: float, advice: str) -> None:
    """Refuse an output that would take more than :data:`MEMORY_SHARE` of this machine's memory."""
    total = physical_memory()
    if total and n_bytes > MEMORY_SHARE * total:
        raise InvalidInput(
            f"{what} would take about {size(n_bytes)}, more than half of this machine's "
            f"{size(total)}; {advice}"
        )


def count(n: float) -> str:
    """A count as digits with commas, or in scientific notation past a quadrillion."""
    return f"{n:,}" if n < 1e15 else f"{n:.3g}"


def check_steps(n_steps: int, n_cases: int = 1, advice: str = "raise dt or shorten t_final") -> None:
    """Refuse runs whose step count is absurd, per case or in total."""
    if n_steps > MAX_STEPS_PER_CASE:
        raise InvalidInput(
            f"{count(n_steps)} steps per case is more than {MAX_STEPS_PER_CASE:,} (hours for one "
            f"trajectory); {advice}"
        )
    if n_steps * n_cases > MAX_TOTAL_STEPS:
        raise InvalidInput(
            f"{n_cases:,} cases x {count(n_steps)} steps = {n_steps * n_cases:.3g} trajectory-steps, more "
            f"than {MAX_TOTAL_STEPS:.0e} (about a month at 50 M/s); {advice}, or split the sweep"
        )


def check_cases(n_cases: int, max_cases: int = MAX_CASES) -> None:
    if n_cases > max_cases:
        raise InvalidInput(
            f"the spec has {n_cases:,} cases, more than --max-cases {max_cases:,}; split the sweep, or raise "
            "--max-cases if this machine can hold its cases and results table"
        )

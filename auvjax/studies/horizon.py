"""Is a horizon long enough for tail metrics? The tail window must cover a period ``2 pi / r_d``
of the reference's circle (under a current the error rotates with the reference, and its maximum
over a shorter window depends on the phase), and the transient must have decayed before the window
starts: the slowest linear mode of the reduced system and of the heading loop
(:func:`auvjax.systems.theorem.settle_time_linear`) by ``e^-decades``.

Only for the paper's law, whose linearisation the theorem module has; other controllers are not
judged.
"""

from __future__ import annotations

import numpy as np

from ..sim.config import Horizon
from ..systems import theorem
from ..systems.params import Gains

#: Each study's horizon when none is given, stated once. A sweep spec's ``[sim]``: a tail window
#: covering a period ``2 pi / r_d`` of the paper's circle (15.7 s at ``r_d = 0.4``) with 20 s
#: before it for the transient (:class:`~auvjax.sim.config.Horizon`'s own defaults).
SWEEP = Horizon()
#: The paper's Section 4 (its summary chooses its own tail window, :func:`auvjax.studies.paper.summary_tail`).
PAPER = Horizon(30.0, 0.01, 10.0)
#: The check of Theorem 1: the slowest sampled gains decay before the 30 s tail window.
CHECK = Horizon(120.0, 0.02, 30.0)
#: The worst-case search at the paper's ``r_d = 0.4`` (a command adapts it to the case's ``r_d``).
SEARCH = Horizon(40.0, 0.02, 16.0)
#: A certified tube's, and its ultimate bound's window (a command adapts it to the loop).
CERTIFY = Horizon(80.0, 0.02, 30.0)

#: Decay of the slowest linear mode before the tail window, for sweep metrics (the check's).
DECADES = 8.0


def needs(gains: Gains, r_d, vehicle, decades: float = DECADES) -> tuple[np.ndarray, np.ndarray]:
    """``(settle, period)`` per case: the time [s] the slowest linear mode needs to decay by
    ``e^-decades`` (inf where it does not decay) and the circle's period ``2 pi / r_d`` [s]."""
    r_d = np.asarray(r_d, float)
    return np.asarray(theorem.settle_time_linear(gains, r_d, decades, vehicle)), 2 * np.pi / r_d


def shortfalls(settle, period, t_final: float, tail: float, decades: float = DECADES) -> list[str]:
    """What a horizon misses, in words, over the cases given (worst case and share); [] if nothing.
    Cases that do not decay at all (inf) are not the horizon's fault and are left out."""
    settle, period = np.atleast_1d(settle), np.atleast_1d(period)
    out = []
    decays = np.isfinite(settle)
    short = decays & (t_final - tail < settle * (1 - 1e-9))
    if short.any():
        share = f" for {short.mean():.0%} of the cases" if short.size > 1 and not short.all() else ""
        out.append(
            f"{t_final - tail:.3g} s before the tail window, where the slowest linear mode needs up to "
            f"{settle[short].max():.3g} s to decay by e^-{decades:g}{share}"
        )
    narrow = tail < period * (1 - 1e-9)
    if narrow.any():
        share = f" for {narrow.mean():.0%} of the cases" if narrow.size > 1 and not narrow.all() else ""
        out.append(
            f"a tail window of {tail:.3g} s, shorter than the period 2 pi / r_d = "
            f"{period[narrow].max():.3g} s{share}"
        )
    return out


def enough(settle, period, min_tail: float = 0.0, min_settle: float = 0.0) -> tuple[float, float]:
    """``(t_final, tail)`` that misses nothing for any of the cases given."""
    settle, period = np.atleast_1d(settle), np.atleast_1d(period)
    tail = max(min_tail, float(period.max()))
    finite = settle[np.isfinite(settle)]
    return tail + max(min_settle, float(finite.max()) if finite.size else 0.0), tail


def decay_needed(peak_err, decades: float, tol: float) -> np.ndarray:
    """How many e-foldings [1] the slowest linear mode needs before the tail window: ``decades``,
    or more where the transient was large: ``ln(peak_err / tol)``, so that what is left of a
    transient of ``peak_err`` is below ``tol`` (a transient of 1e6 m decayed by e^-8 is still 335 m:
    judging it on the horizon would report a false counterexample). Inf where it diverged."""
    peak = np.asarray(peak_err, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.maximum(decades, np.where(np.isfinite(peak), np.log(np.maximum(peak, tol) / tol), np.inf))

"""One stability diagnosis for every command: does the closed loop converge?

"Converges" means what Theorem 1 is about: the tracking error settles to a steady state, zero
without a current and a bounded periodic one under a constant current. Every command that prints
a number which depends on it (an ISS gain, a slope, an ultimate bound, a settling time) states the
verdict beside it, from the same evidence, and prints the number as valid only when the verdict is
``"converges"``.

The evidence, strongest first:

- **the loop's linearisation** (the paper's law on the paper's plant, unstressed): once the
  heading has converged (its loop ``r_e' = -psi_e - k4 r_e`` is linear and exact) the position
  error obeys the reduced system ``x' = A x + b u_c`` of :mod:`auvjax.systems.theorem` exactly.
  ``A`` not Hurwitz, or ``k4 <= 0``: the loop does not converge, whatever a finite simulation
  shows. ``A`` Hurwitz: it converges, and a simulated case is judged converged once its slowest
  mode has decayed by ``e^-decades`` before the tail window, or by more after a large transient
  (:func:`auvjax.studies.horizon.decay_needed`); else the horizon is too short to judge it.
- **Theorem 1's conditions**: sufficient, not necessary; when they hold the Lyapunov bound applies.
- **the simulated tail**: a case that diverged or went non-finite does not converge; a case with
  no linearisation (another controller or plant, or a stressor that changes the loop) converges
  when it settled (its error stayed below ``settle_tol`` over the tail window) and is undecided
  otherwise: a bounded tail over a finite horizon is not convergence.

Over many cases the verdicts are counted: one case that does not converge makes the whole
``"does-not-converge"``; otherwise it reads ``"converges"`` when every judged case converges (the
undecided ones are counted beside it, not judged) and ``"undecided"`` when no case was judged, or
when Systems are compared (a controller, plant or reference axis) and one of them had no case
judged (a design model's settled cases do not speak for a vehicle's).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..systems import inputs, theorem
from ..systems.base import System
from ..systems.params import Gains, Vehicle
from ..systems.schema import worded
from . import horizon

VERDICTS = ("converges", "does-not-converge", "undecided")

#: Per-case reasons, each with its verdict and its words (``{n}``: the count of cases).
REASONS = {
    "linearisation-stable": (
        "converges",
        "converge (a stable linearisation whose slowest mode decayed before the tail window)",
    ),
    "settled": ("converges", "settled (below settle_tol over the tail window)"),
    "diverged": ("does-not-converge", "diverged"),
    "nonfinite": ("does-not-converge", "went non-finite"),
    "linearisation-unstable": ("does-not-converge", "have an unstable linearisation"),
    "horizon-short": (
        "undecided",
        "are undecided: the horizon is too short for their slowest linear mode to decay",
    ),
    "not-settled": (
        "undecided",
        "are undecided: bounded but not settled, with no linearisation to judge them (another law or "
        "plant, or a stressor that changes the loop)",
    ),
}


@dataclass(frozen=True)
class Stability:
    """A verdict (one of :data:`VERDICTS`), why, the evidence it rests on, what would help, and
    over many cases the count of each verdict."""

    verdict: str
    reason: str
    evidence: dict = field(default_factory=dict)
    helps: tuple[str, ...] = ()
    counts: dict | None = None

    @classmethod
    def from_dict(cls, d: dict) -> Stability:
        """The inverse of :meth:`to_dict` (its helps as written there)."""
        return cls(
            d["verdict"], d["reason"], d.get("evidence", {}), tuple(d.get("helps", ())), d.get("counts")
        )

    @property
    def converges(self) -> bool:
        return self.verdict == "converges"

    def to_dict(self, spell=None) -> dict:
        """``{verdict, reason, evidence[, helps][, counts]}`` (JSON-ready); ``spell`` writes the
        parameters the helps name (``{t_final}``) as a command's flags."""
        out: dict[str, Any] = {"verdict": self.verdict, "reason": self.reason, "evidence": self.evidence}
        if self.helps:
            out["helps"] = [worded(h, spell) for h in self.helps]
        if self.counts is not None:
            out["counts"] = self.counts
        return out

    def line(self, spell=None) -> str:
        """One plain line for a printed summary."""
        helps = f"; what would help: {'; '.join(worded(h, spell) for h in self.helps)}" if self.helps else ""
        return f"stability: {self.verdict}: {self.reason}{helps}"


def has_linearisation(system: System | None) -> bool:
    """True for the paper's law on the paper's plant (the fast kernel or the generic one), whose
    linearisation :mod:`auvjax.systems.theorem` has."""
    from ..systems import registry, yang_li
    from ..systems.errorsystem import ErrorKernel

    if system is None or isinstance(system, ErrorKernel):
        return True
    return getattr(system, "controller", None) is yang_li.CONTROLLER and getattr(system, "plant", None) is (
        registry.FOSSEN
    )


def linearisation(gains: Gains, r_d, vehicle: Vehicle = Vehicle()) -> dict[str, np.ndarray]:
    """Per case: the largest real part of the reduced system's eigenvalues and of the heading
    loop's (``s^2 + k4 s + 1``) [1/s], and whether both are negative."""
    reduced = theorem.max_real_eig(theorem.reduced_system(gains, r_d, vehicle)[0])
    k4 = np.asarray(gains.k4, float)
    heading = np.where(k4 >= 2, -(k4 - np.sqrt(np.maximum(k4**2 - 4, 0))) / 2, -k4 / 2)
    return {
        "reduced_max_real_eig": reduced,
        "heading_max_real_eig": heading,
        "stable": (reduced < 0) & (heading < 0),
    }


def remedies(gains: Gains, r_d: float, vehicle: Vehicle = Vehicle()) -> list[str]:
    """Where Theorem 1's conditions hold for this vehicle, in words: the ``k1`` interval where (12)
    holds at this ``r_d`` (with ``k2 = k1 m11/m22``), or the largest ``r_d`` at which some ``k1``
    does (:func:`~auvjax.systems.theorem.k1_interval`, :func:`~auvjax.systems.theorem.largest_r_d`)."""
    lo, hi = (float(v) for v in theorem.k1_interval(r_d, vehicle))
    top = float(theorem.largest_r_d(vehicle))
    ratio = float(np.asarray(vehicle.m11, float) / np.asarray(vehicle.m22, float))
    if np.isfinite(lo):
        return [
            f"Theorem 1's conditions hold at r_d = {r_d:g} for {lo:.4g} < k1 < {hi:.4g} with k2 = k1 m11/m22 "
            f"= k1 * {ratio:.4g} and any k3, k4 > 0"
        ]
    return [
        f"no k1 satisfies (12) at r_d = {r_d:g} for this vehicle; some k1 does only for r_d < {top:.4g} rad/s"
    ]


def of_gains(gains: Gains, r_d: float, vehicle: Vehicle = Vehicle()) -> Stability:
    """The verdict on one gain set from its linearisation and Theorem 1's conditions, no simulation."""
    lin = {k: float(v) for k, v in linearisation(gains, r_d, vehicle).items()}
    v = theorem.verdict(gains, r_d, vehicle)
    evidence = {
        "basis": "linearisation",
        "reduced_max_real_eig": lin["reduced_max_real_eig"],
        "heading_max_real_eig": lin["heading_max_real_eig"],
        "theorem_1_holds": v["holds"],
        "theorem_1_failed": v["failed"],
    }
    where = [] if v["holds"] else remedies(gains, r_d, vehicle)
    evidence["theorem_1_holds_where"] = where
    if not lin["stable"]:
        eig = lin["reduced_max_real_eig"]
        which = (
            f"the reduced position system has an eigenvalue with real part {eig:+.4g} 1/s"
            if lin["reduced_max_real_eig"] >= 0
            else f"the heading loop has k4 = {float(np.asarray(gains.k4)):g} <= 0"
        )
        return Stability(
            "does-not-converge", f"the linearisation is unstable: {which}", evidence, tuple(where)
        )
    slowest = max(lin["reduced_max_real_eig"], lin["heading_max_real_eig"])
    why = (
        "Theorem 1's conditions hold"
        if v["holds"]
        else f"Theorem 1's conditions fail ({', '.join(v['failed'])}) but they are sufficient, not necessary"
    )
    return Stability(
        "converges", f"the linearisation is stable (slowest mode {slowest:+.4g} 1/s); {why}", evidence
    )


def _column(table, columns: Mapping[str, Any], name: str, n: int) -> np.ndarray:
    """One input per case: the table's column, else the shared value, else its default."""
    from ..systems import yang_li

    if name in table:
        return np.asarray(table[name].to_numpy(), float)
    if name in inputs.COMMON:
        return np.broadcast_to(np.asarray(inputs.value(columns, name), float), (n,))
    given = columns.get(name)
    default = {s.name: s.default for s in yang_li.CONTROLLER.gain_specs()}.get(name)
    return np.broadcast_to(np.asarray(default if given is None else given, float), (n,))


def stressed(table, base: Mapping[str, Any]) -> np.ndarray:
    """Per case: does a stressor change the loop from the one the linearisation describes?"""
    n = len(table)
    out = np.zeros(n, bool)
    for s in inputs.STRESSORS:
        if s.name in table:
            values = table[s.name].to_numpy()
        elif base.get(s.name) is not None:
            values = np.broadcast_to(base[s.name], (n,))
        else:
            continue
        values = np.asarray(values, float)
        neutral = s.default if s.default is not None else np.nan
        out |= np.isfinite(values) & (values != neutral) if s.default is not None else np.isfinite(values)
    return out


def judge(
    table,
    sim,
    base: Mapping[str, Any] | None = None,
    system: System | Mapping[str, System] | None = None,
    decades: float = 8.0,
    tol: float | None = None,
) -> np.ndarray:
    """Per case, the key of :data:`REASONS` that decides it (``tol``: what is left of a transient
    when it counts as decayed, ``sim.settle_tol`` by default).

    Args:
        table: one row per case, with the engine's ``status`` and ``settling_time`` and every
            input that varies between cases (a ``controller`` column names each case's System
            when ``system`` is a mapping of them).
        sim: the :class:`~auvjax.sim.config.SimConfig` the cases ran under.
        base: the inputs every case shares.
        system: what was simulated (the paper's law by default).
    """
    base = dict(base or {})
    n = len(table)
    status = np.asarray(table["status"].astype(str).to_numpy())
    out = np.full(n, "not-settled", dtype=object)
    settled = np.isfinite(np.asarray(table["settling_time"], float))
    out[settled] = "settled"
    if isinstance(system, Mapping):
        from ..sim.cases import row_labels, text_columns

        labels = row_labels(
            table, tuple(c for c in text_columns(table) if c in ("controller", "plant", "reference"))
        )
        linear = (
            np.array([has_linearisation(system[c]) for c in labels])
            if labels is not None
            else np.full(n, all(has_linearisation(s) for s in system.values()))
        )
    else:
        linear = np.full(n, has_linearisation(system))
    linear &= ~stressed(table, base)
    if linear.any():
        rows = table.loc[linear]
        m = len(rows)
        columns = {**base, **{k: rows[k].to_numpy() for k in rows.columns if k in inputs.COMMON}}
        vehicle = Vehicle(*(_column(rows, columns, k, m) for k in Vehicle._fields))
        r_d = _column(rows, columns, "r_d", m)
        gains = _gains(rows, columns, vehicle, m)
        lin = linearisation(gains, r_d, vehicle)
        tol = sim.settle_tol if tol is None else tol
        need = horizon.decay_needed(rows["peak_err"], decades, tol) if "peak_err" in rows else decades
        settle = theorem.settle_time_linear(gains, r_d, need, vehicle)
        short = settle * (1 - 1e-9) > sim.t_final - sim.tail  # (the tolerance of horizon.shortfalls)
        verdicts = np.where(short, "horizon-short", "linearisation-stable")
        out[linear] = np.where(lin["stable"], verdicts, "linearisation-unstable")
    out[status == "diverged"] = "diverged"
    out[status == "nonfinite"] = "nonfinite"
    return out


def _gains(table, columns, vehicle: Vehicle, n: int) -> Gains:
    from ..systems import yang_li

    given = {k: _column(table, columns, k, n) for k in ("k1", "k3", "k4")}
    if "k2" in table or columns.get("k2") is not None:
        k2 = _column(table, columns, "k2", n)
    else:
        k2 = np.asarray(yang_li.CONTROLLER.derived({"k1": given["k1"]}, vehicle).get("k2"), float)
        k2 = np.broadcast_to(k2, (n,))
    return Gains(given["k1"], k2, given["k3"], given["k4"])


def of_cases(
    table,
    sim,
    base: Mapping[str, Any] | None = None,
    system: System | Mapping[str, System] | None = None,
    decades: float = 8.0,
    helps: tuple[str, ...] = (),
    tol: float | None = None,
) -> Stability:
    """The verdict over many cases (:func:`judge`), with the count of each verdict and reason."""
    reasons = judge(table, sim, base, system, decades, tol)
    keys, counts = np.unique(reasons.astype(str), return_counts=True)
    by_reason = {k: int(c) for k, c in zip(keys, counts, strict=True)}
    by_verdict = {v: 0 for v in VERDICTS}
    for k, c in by_reason.items():
        by_verdict[REASONS[k][0]] += c
    n = len(reasons)
    evidence: dict[str, Any] = {"cases": n, "by_reason": by_reason}
    status = table["status"].astype(str)
    bad = status != "ok"
    if bad.any() and "peak_F_r" in table:  # (how large the inputs of the failed cases grew)
        failed = table.loc[bad.to_numpy()]
        for k in ("peak_F_u", "peak_F_r"):
            v = failed[k].to_numpy(float)
            v = v[np.isfinite(v)]
            evidence[f"{k}_not_ok"] = float(v.max()) if v.size else None
    if "linearisation-unstable" in by_reason or "horizon-short" in by_reason:
        evidence["t_final"], evidence["tail"] = sim.t_final, sim.tail
    words = "; ".join(
        f"{c} of {n} cases {REASONS[k][1]}" for k, c in sorted(by_reason.items(), key=lambda kc: -kc[1])
    )
    peaks = [(k, evidence.get(f"{k}_not_ok")) for k in ("peak_F_u", "peak_F_r")]
    if any(v is not None for _, v in peaks):  # (how large the failed cases' inputs grew)
        unit = {"peak_F_u": "N", "peak_F_r": "N m"}
        words += (
            " (their inputs reached "
            + ", ".join(f"{k} {v:.3g} {unit[k]}" for k, v in peaks if v is not None)
            + ")"
        )
    unjudged = _unjudged_systems(table, system, reasons)
    if by_verdict["does-not-converge"]:
        verdict = "does-not-converge"
    elif not by_verdict["converges"]:
        verdict = "undecided"
    elif unjudged:  # (a compared System none of whose cases was judged: no verdict speaks for it)
        verdict = "undecided"
        evidence["unjudged"] = unjudged
        words = (
            f"every judged case ({by_verdict['converges']} of {n}) converges, but no case of "
            f"{', '.join(unjudged)} was judged: {words}"
        )
    else:  # (every judged case converges; the undecided ones are counted, not judged)
        verdict = "converges"
        if by_verdict["undecided"]:
            words = (
                f"every judged case ({by_verdict['converges']} of {n}) converges, the rest undecided: {words}"
            )
    if "horizon-short" not in by_reason and "not-settled" not in by_reason:
        helps = ()  # (a longer horizon would not help)
    elif "horizon-short" in by_reason and not helps:
        helps = (
            "a longer horizon ({t_final}), so that the slowest linear mode decays before the tail window",
        )
    elif "not-settled" in by_reason and not helps:
        still = (_column(table, dict(base or {}), "V_C", n) == 0.0) & (
            np.asarray(reasons, str) == "not-settled"
        )
        if still.any():  # (current-free cases that did not settle: the horizon is what is short)
            helps = (
                f"a longer horizon ({{t_final}}) or tail window ({{tail}}): {int(still.sum())} current-free "
                "case(s) did not settle within settle_tol over the tail",
            )
        else:
            helps = (
                "a current-free run judges convergence by settling; under a current no simulation alone can",
            )
    return Stability(verdict, words, evidence, tuple(helps), by_verdict)


def _unjudged_systems(table, system, reasons) -> list[str]:
    """The compared Systems' labels (``system`` a mapping) none of whose cases was judged."""
    if not isinstance(system, Mapping) or len(system) < 2:
        return []
    from ..sim.cases import row_labels, text_columns

    labels = row_labels(
        table, tuple(c for c in text_columns(table) if c in ("controller", "plant", "reference"))
    )
    if labels is None:
        return []
    judged = np.array([REASONS[r][0] != "undecided" for r in np.asarray(reasons, str)])
    out = []
    for label in dict.fromkeys(labels.tolist()):
        mine = np.array([lab == label for lab in labels])
        if not judged[mine].any():
            out.append(label if isinstance(label, str) else " / ".join(map(str, label)))
    return out


def combined(prior: Stability, cases: Stability) -> Stability:
    """One verdict from a gain set's linearisation (:func:`of_gains`) and its simulated cases
    (:func:`of_cases`): an unstable linearisation decides, whatever a finite horizon showed;
    otherwise the cases do. The evidence keeps both."""
    evidence = {"linearisation": prior.evidence, "simulation": cases.evidence}
    if prior.verdict == "does-not-converge":
        return Stability(prior.verdict, prior.reason, evidence, prior.helps, cases.counts)
    reason = f"{cases.reason}; {prior.reason}"
    return Stability(cases.verdict, reason, evidence, cases.helps or prior.helps, cases.counts)

"""Certified error tubes (``auvjax certify``): a guaranteed upper bound on the position error of
every trajectory from a box of initial errors under every constant current of a set.

The model certified is the engine's: the paper's nominal loop in error coordinates
(:mod:`auvjax.systems.errorsystem`), integrated by classical RK4 at the step ``dt``. Its structure
makes most of the problem exact:

1. **The heading and the reference are linear and known.** ``psi_e' = r_e``,
   ``r_e' = -psi_e - k4 r_e`` and ``v_d' = -(m11/m22) u_d r_d - (d22/m22) v_d`` do not depend on
   the position loop, so RK4's values of ``r_e`` at every stage of every step are linear in
   ``(psi_e(0), r_e(0))``, and ``v_d``'s are known (``v_d(0) = 0``).
2. **Given the heading, the rest is linear.** In
   ``X = (y_e, z, v_e, z_u, cos psi_e - 1, sin psi_e, u_c, v_c, 1)``, an affine function of the
   engine's state (``u_c, v_c`` the current in the body frame, carried as the engine carries
   them), the loop is ``X' = A(r_e, v_d) X`` with ``A`` bilinear in ``(r_e, v_d)`` (read off the
   engine's own right-hand side). RK4 commutes with affine changes of coordinates, so the
   engine's steps are ``X_{n+1} = P_n X_n``, ``P_n`` the RK4 matrix of the four stage matrices.
   ``X_0 = L(psi_e(0)) w`` with ``w = (x_e, y_e, u_e, v_e, u_bar, v_bar, 1)(0)``, ``(u_bar,
   v_bar)`` the current in the reference's initial body frame (``V (cos, sin)(beta - psi_d0)``),
   and the position error is ``p_n = C X_n`` (``x_e = z + k1 y_e + v_c / r_d``). So ``p_n = C
   Phi_n L w`` is linear in every uncertain input except the heading's ``y = (psi_e, r_e)(0)``.
3. **Exact in w.** For a fixed map the largest ``|p_n|`` over the box of initial errors and the
   sector of currents (speed ``[0, V]``, directions ``[B0, B1]``) is ``max_d h(d)`` over unit
   directions ``d``, ``h`` the support function (closed forms for a box and a sector); with ``D``
   directions evenly spaced, ``|p| <= max_i h(d_i) / cos(pi / D)``. No partition of the initial
   box or of the current is needed, and one propagation serves every largest speed ``V``.
4. **The heading: cells and a first-order Taylor model.** The heading box is split into cells.
   Per cell, ``Psi_n(y) = Phi_n(y) L(psi_e(0))`` is carried as the centre's value, its exact
   derivatives ``J_n`` in ``y`` and a remainder bound: ``Psi_n(y) = Psi_n + J_n dy + E_n``
   (:func:`propagate`). The first-order model is bilinear in ``(dy, w)``, so its largest ``|p|``
   is exact too (the support function at the four corners of ``dy``). The remainder's columns
   are bounded block by block in the real modal basis of the position loop's linearisation (its
   modes, and the two carrier pairs, as blocks of at most two coordinates) by a comparison
   system driven by second-order terms only: the step matrices' second-order part in the stage
   deviations (:func:`second_order`), ``P'_n dy J_n dy``, and ``cos``/``sin``'s remainder in
   ``L``. It shrinks with the square of the cells' width. Boxes would wrap as the loop rotates;
   the modal 2-norm contracts as the loop does. The tube is the maximum over cells.

5. **For ever.** Once the heading has converged, the RK4 step is ``P_inf`` (``r_e = 0``,
   ``v_d = v*``), under which the position loop is driven by the neutral part (carriers, current,
   1) and has the steady state ``x = Z n`` (:func:`limit`). In coordinates measured from it
   (``basis(steady=True)``) the remainder stops feeding the position loop through the current; the
   tube is the smaller of the two bases' at every step. From the enclosure at ``t_final`` on,
   :func:`forever` bounds what is left of the transient and of the heading's and ``v_d``'s
   convergence for all later steps, so ``ultimate_bound = max(window, after t_final)`` holds at
   every step from ``t_final - tail`` on, for ever (the steady state's part is the exact largest
   error of the RK4 model's periodic steady state, whatever the current's direction).

6. **The ODE.** The ODE's step from the exact heading and ``v_d`` is the flow ``Phi_n``; an
   entrywise bound ``Delta_n >= |Phi_n - P_n|`` uniform over the heading box (:func:`ode_defect`:
   RK4's local error from the exact state by majorant series, and the step matrix at the exact
   against RK4's stage values) is added to the second-order bound, so the Taylor model encloses
   the ODE's ``X`` at every step as well as RK4's. Between the steps, ``|p(t)| <= max(bound_n,
   bound_{n+1}) + (h/2) L_n`` on ``[t_n, t_{n+1}]``, ``L_n`` a bound on ``|p'| = |C A X|`` over the
   step (exact in ``w`` for the model at ``t_n``, majorants for the variation within the step):
   ``Tube.bound[n]`` is for the interval ``[t_{n-1}, t_n]``, ``Tube.at_steps[n]`` for ``t_n``.
   :func:`forever` shows the invariant set after ``t_final`` for the exact flow too (``ode=True``).

7. **Rounding.** The model certified is the exact one: the float parameters, the step ``h`` and
   the box as exact reals, RK4 (and the ODE) in exact arithmetic. What the tube computes in
   float64 (IEEE binary64, round to nearest, ``u = 2^-53``; XLA on the CPU: correctly rounded
   ``+ - * / sqrt``, fused multiply-adds or not) is enclosed by a-priori bounds (Higham, Accuracy
   and Stability of Numerical Algorithms, 2nd ed., Lemmas 3.1 and 3.3 and eq. (3.13):
   ``gamma_k |A| |B|`` for a product of inner dimension ``k`` in any order; ``gamma_d`` times the
   program on absolute values for a straight-line program of depth ``d``; :func:`gamma`,
   :func:`up`) and folded into the remainder, which may cover any computed centre and derivative:

   - the inputs: the system matrices against the engine's right-hand side evaluated in exact
     rationals (:func:`matrix_rounding`); the heading's and ``v_d``'s RK4 stage values against
     their exact recursions (:func:`upstream_enclosure`: midpoint-radius, the heading's in a
     basis where its step contracts); the basis' computed inverse (:func:`coordinates`: the
     remainder is bounded in ``S X``, ``S`` the float inverse, and ``S^-1 = T (I + W)``); the
     float cells' cover of the box (:func:`covering_half`); ``cos``/``sin`` of the cells' centres
     and of the support directions by glibc on the host (within 1 ulp on x86_64 by the glibc
     manual's "Known Maximum Errors in Math Functions"; 4 allowed), ``L`` and the initial
     remainder (:func:`initial_remainder`);
   - every step (:func:`propagate`): the products ``P Psi``, ``P J + P' Psi``; the float step
     matrix and its derivatives against the exact model's at the exact stage values; the block
     norms and the remainder's recursion (raised at every step, so the computed ``eps_n`` is at
     least the exact recursion's);
   - every emitted bound: the support function's arguments and evaluation, the direction grid
     and its ``1 / cos(pi / D)``, a partial arc of currents decided without XLA's
     ``arctan2``/``cos`` (:func:`arc_support_rigorous`), the remainder's weights
     (:func:`position_blocks`);
   - the ODE's ``Delta_n`` and the variation within a step (:func:`ode_defect` with
     ``rigorous``): the exact heading flow and ``v_d(t)`` in 40-digit mpmath with radii, ``H^j``
     in exact rationals, every input's radius in its absolute values, glibc's ``exp``/``expm1``,
     and its majorants raised for their depth; the bound on ``|p'|`` between the steps
     (``emit_ode``): the inputs' radii times an entrywise bound of ``|X|`` and the products'
     own rounding.

   Underflow adds at most :data:`TINY` (absolute) per majorant and step, for inputs below
   :data:`MAX_ENTRY` (checked, :func:`rounding_inputs`). The rounding terms raise the tube by a
   few 1e-9 relative (3.2e-9 on the paper's box, 0.60593633179 -> 0.60593633376 m; mostly the
   products' rounding, ``gamma_10 |P|`` per step, on the carriers, which do not decay).
   - after ``t_final`` (:func:`after_inputs`, :func:`forever`): the limit step of the exact
     model, RK4's in exact rationals and the ODE's ``expm(h A_inf)`` by an enclosed Taylor series
     (:mod:`auvjax.studies.verified`); any computed steady state ``Z`` with its residual ``P_xx Z
     + P_xn - Z P_nn`` carried as a source (exact arithmetic on the floats); the powers' ``sup``
     and ``sum`` by midpoint-radius recursions; every 2-norm verified by an exact ``LDL^T``;
     the neutral part's non-expansion shown exactly (RK4's ``I - P_nn^T P_nn`` positive
     semidefinite by its principal minors; the ODE's ``A_nn`` skew); the heading at ``t_final``
     (RK4's ``P_h^n`` in exact rationals, the flow by 40-digit mpmath with radii);
     exponentials, roots and powers by mpmath's interval arithmetic; the combination in exact
     rationals, rounded up once; the bounds at ``t_final`` it starts from (``at_end``) raised
     for their products and norms.

Soundness (:data:`SOUNDNESS`; ``covers`` in ``certify.json``: ``"rk4-steps"``, ``"ode"``,
``"rounding"``, ``"for-ever"``): for the RK4-discretised model at every step time and for the ODE
at every time, over ``[0, t_final]`` and for ever after, with rounding (7) enclosed throughout
(``Tube.bound`` and ``at_steps``: RK4's steps and the ODE, at and between the steps;
``tube(cfg, ode=False)``: RK4's steps alone; ``rounding=False`` for the tube up to ``t_final`` of
the float model as if exact, a relative :data:`MARGIN` added).
The ultimate bound is reported only when the loop is judged to converge and the tube contracts
into the tail window (:func:`diagnose`). Saturation is not supported: it breaks the linearity of 2.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from fractions import Fraction
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..sim.cases import pad_rows
from ..sim.config import Horizon, Timed, timed
from ..sim.integrate import n_steps_for, rk4_step
from ..systems import registry
from ..systems.errorsystem import ErrorState, rhs
from ..systems.params import Gains, Vehicle
from ..systems.schema import InvalidInput
from . import horizon as horizon_mod
from . import verified
from .search import Box, adam
from .verified import TINY, TINY_NORM, U, gamma, up
from .verified import radius_of as _radius_of
from .verified import up_float as _up_float

#: Relative margin added to the tube's bounds up to t_final: an allowance beyond the enclosed rounding
#: (the module docstring's 7), and the only one of the float model's tube with ``rounding=False``.
MARGIN = 1e-9
#: The modal basis is used only below this condition number (a nearly defective loop falls back).
MAX_COND = 1e8
#: The bases of the deviation bound (:func:`basis`).
BASES = ("modal", "modal-box", "identity")
TWO_PI = 2 * math.pi


@timed
@dataclass(frozen=True)
class CertifyConfig(Timed):
    """What is certified: gains, reference, the box of initial errors, the current set, the
    horizon, and the method's resolution."""

    gains: Gains = field(default_factory=Gains)
    r_d: float = 0.4
    vehicle: Vehicle = field(default_factory=Vehicle)
    u_d: float = 5.0
    psi_d0: float = math.pi / 6  # the reference's initial heading (the current's direction is absolute)
    vc_max: float = 0.2
    beta_min: float = 0.0
    beta_max: float = TWO_PI
    pos_box: float = 0.5  # |x_e|, |y_e| <= A [m]
    psi_box: float = 0.2  # |psi_e| <= P [rad]
    vel_box: float = 0.2  # |u_e|, |v - v_d| [m/s], |r_e| [rad/s] <= W
    horizon: Horizon = horizon_mod.CERTIFY  # its tail: the ultimate bound's window
    partitions: tuple[int, int] = (8, 8)  # cells of the heading box (psi_e, r_e)
    directions: int = 64
    basis: str = "modal"

    def validate(self) -> None:
        """Raise :class:`InvalidInput` naming the first setting out of its range."""
        for name in ("k1", "k2", "k3", "k4"):
            v = float(getattr(self.gains, name))
            if not (math.isfinite(v) and v > 0):
                raise InvalidInput(f"{{{name}}} must be a finite gain > 0, got {v:g}", name)
        for name, v in self.vehicle._asdict().items():
            if not (math.isfinite(float(v)) and float(v) > 0):
                raise InvalidInput(f"{{{name}}} must be finite and > 0, got {float(v):g}", name)
        if not (math.isfinite(self.r_d) and 0 < self.r_d):
            raise InvalidInput(
                f"{{r_d}} must be > 0 rad/s (the controller divides by r_d), got {self.r_d:g}", "r_d"
            )
        if not math.isfinite(self.u_d) or not math.isfinite(self.psi_d0):
            raise InvalidInput("{u_d} and the reference heading must be finite", "u_d")
        for name in ("vc_max", "pos_box", "psi_box", "vel_box"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InvalidInput(f"{{{name}}} must be a finite value >= 0, got {v:g}", name)
        if self.psi_box > math.pi:
            raise InvalidInput(
                f"{{psi_box}} must be <= pi (a heading error), got {self.psi_box:g}", "psi_box"
            )
        if not (
            math.isfinite(self.beta_min) and math.isfinite(self.beta_max) and self.beta_min <= self.beta_max
        ):
            raise InvalidInput(
                f"{{beta_min}} <= {{beta_max}}, both finite [rad], got {self.beta_min:g}, {self.beta_max:g}",
                "beta_min",
                names=("beta_max",),
            )
        if not (math.isfinite(self.dt) and 0 < self.dt <= 1):
            raise InvalidInput(f"{{dt}} must be in (0, 1] s, got {self.dt:g}", "dt")
        if not (math.isfinite(self.t_final) and self.dt <= self.t_final <= 3600):
            raise InvalidInput(
                f"{{t_final}} must be between {{dt}} and 3600 s, got {self.t_final:g}", "t_final"
            )
        if not (math.isfinite(self.tail) and 0 < self.tail <= self.t_final):
            raise InvalidInput(
                f"{{tail}} must be in (0, t_final = {self.t_final:g}] s, got {self.tail:g}", "tail"
            )
        steps = n_steps_for(self.t_final, self.dt)[0]
        if steps > 200_000:
            raise InvalidInput(
                f"{{t_final}} / {{dt}} = {steps:,} steps; at most 200,000 (raise {{dt}})", "dt"
            )
        if len(self.partitions) != 2 or any(int(p) < 1 or int(p) > 256 for p in self.partitions):
            raise InvalidInput(
                f"{{partitions}} must be one or two integers in [1, 256], got {self.partitions}", "partitions"
            )
        if not 8 <= self.directions <= 4096:
            raise InvalidInput(f"{{directions}} must be in [8, 4096], got {self.directions}", "directions")
        cells = int(self.partitions[0]) * int(self.partitions[-1])
        bases = 2 if self.basis == "modal" else 1  # (the modal tube runs in two bases, _tube)
        if bases * cells * steps > MAX_CELL_STEPS:
            raise InvalidInput(
                f"{{partitions}} {self.partitions[0]} {self.partitions[-1]} over {steps:,} steps"
                + (" in two bases" if bases == 2 else "")
                + f" is {bases * cells * steps:,} cell-steps, more than {MAX_CELL_STEPS:,} (minutes on "
                "a CPU): use fewer {partitions}, a shorter {t_final} or a larger {dt}",
                "partitions",
            )
        if self.basis not in BASES:
            raise InvalidInput(f"{{basis}} must be one of {', '.join(BASES)}, got {self.basis!r}", "basis")
        growth, largest = rk4_step_growth(self)
        if growth >= 1:
            raise InvalidInput(
                f"{{dt}} {self.dt:g} s makes the RK4 loop unstable (an amplification |R(h lambda)| = "
                f"{growth:.4g} >= 1 per step for a mode of the linearisation): the tube would certify the "
                f"discretisation's blow-up, not the loop; use {{dt}} < {largest:.3g}",
                "dt",
            )

    @property
    def steps(self) -> tuple[int, float]:
        return n_steps_for(self.t_final, self.dt)

    @property
    def full_circle(self) -> bool:
        return self.beta_max - self.beta_min >= TWO_PI * (1 - 1e-12)


def rk4_amplification(z: np.ndarray) -> np.ndarray:
    """``|R(z)|``, ``R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24``: classical RK4's growth per step of
    the mode ``exp(lambda t)`` at ``z = h lambda``."""
    return np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)


def rk4_step_growth(cfg: CertifyConfig) -> tuple[float, float]:
    """``(largest |R(h lambda)|, the largest stable step)`` over the modes of the loop's
    linearisation (:func:`auvjax.studies.stability.linearisation`: the reduced position system,
    the heading loop, and the current's rotation ``+-i r_d`` in the body frame), those stable or
    neutral in continuous time: below 1 at a small enough step; the largest such step by bisection."""
    from ..systems import theorem

    A, _ = theorem.reduced_system(cfg.gains, cfg.r_d, cfg.vehicle)
    k4 = float(cfg.gains.k4)
    lam = np.concatenate([np.linalg.eigvals(A), np.roots([1.0, k4, 1.0]), [1j * cfg.r_d, -1j * cfg.r_d]])
    lam = lam[lam.real <= 0]  # (an unstable mode is the loop's, not the step's: stability says so)
    growth = float(rk4_amplification(cfg.dt * lam).max())
    lo, hi = 0.0, max(cfg.dt, 1.0)
    while rk4_amplification(hi * lam).max() < 1:
        hi *= 2
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if rk4_amplification(mid * lam).max() < 1 else (lo, mid)
    return growth, lo


# -- the model in X coordinates ------------------------------------------------------------


def engine_columns(cfg: CertifyConfig, V_C=1.0, beta_C=0.0) -> dict:
    """Inputs of the paper's fast kernel for ``cfg`` (the vehicle's initial state at the reference's)."""
    g = cfg.gains
    return {
        **cfg.vehicle._asdict(),
        "k1": g.k1,
        "k2": g.k2,
        "k3": g.k3,
        "k4": g.k4,
        "r_d": cfg.r_d,
        "u_d": cfg.u_d,
        "psi_d0": cfg.psi_d0,
        "V_C": V_C,
        "beta_C": beta_C,
    }


def _coeffs(cfg: CertifyConfig):
    _, k = registry.paper().prepare(engine_columns(cfg), cfg.dt, jnp)
    return jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), k)


def to_engine(X, r_e, v_d, cfg: CertifyConfig) -> ErrorState:
    """The engine's state (with ``V_C = 1``: its carriers are ``u_c, v_c``) of ``X``; ``psi_e``
    is set to 0, as it enters only ``r'``, which X does not carry."""
    g = cfg.gains
    y_e, z, v_e, z_u, ch, s_e, u_c, v_c, one = X
    return ErrorState(
        x_e=z + g.k1 * y_e + v_c / cfg.r_d,
        y_e=y_e,
        c_e=ch + one,
        s_e=s_e,
        psi_e=jnp.zeros_like(y_e),
        u=z_u - g.k2 * z + cfg.u_d * one,
        v=v_e + v_d * one,
        r=cfg.r_d + r_e,
        v_d=v_d,
        p_c=u_c,
        q_c=v_c,
    )


def from_engine(x: ErrorState, cfg: CertifyConfig) -> jnp.ndarray:
    """``X`` of an engine state of a case with current speed 1 (the inverse of :func:`to_engine`)."""
    g = cfg.gains
    z = x.x_e - g.k1 * x.y_e - x.q_c / cfg.r_d
    one = jnp.ones_like(x.y_e)
    return jnp.stack([x.y_e, z, x.v - x.v_d, (x.u - cfg.u_d) + g.k2 * z, x.c_e - 1, x.s_e, x.p_c, x.q_c, one])


def x_rhs(X, r_e, v_d, cfg: CertifyConfig, k=None) -> jnp.ndarray:
    """``X'`` by the engine's right-hand side (:func:`auvjax.systems.errorsystem.rhs`)."""
    k = _coeffs(cfg) if k is None else k
    x = to_engine(X, r_e, v_d, cfg)
    dx, _ = rhs(x, k)
    g = cfg.gains
    dz = dx.x_e - g.k1 * dx.y_e - dx.q_c / cfg.r_d
    return jnp.stack(
        [dx.y_e, dz, dx.v - dx.v_d, dx.u + g.k2 * dz, dx.c_e, dx.s_e, dx.p_c, dx.q_c, jnp.zeros_like(dz)]
    )


def system_matrices(cfg: CertifyConfig) -> np.ndarray:
    """``(A00, Ar, Av, Arv)`` with ``A(r_e, v_d) = A00 + r_e Ar + v_d Av + r_e v_d Arv`` (9 x 9 each).

    Read off the engine's right-hand side: its Jacobian in the first eight coordinates and its
    value at ``X = (0, ..., 0, 1)`` as the last column (it is affine in X)."""
    k = _coeffs(cfg)
    e_one = jnp.zeros(9).at[8].set(1.0)

    def A(r_e, v_d):
        f = lambda X: x_rhs(X, r_e, v_d, cfg, k)  # noqa: E731
        J = jax.jacfwd(f)(e_one)
        return J.at[:, 8].set(f(e_one))

    a00, a10, a01, a11 = (np.asarray(A(r, v)) for r, v in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)))
    mats = np.stack([a00, a10 - a00, a01 - a00, a11 - a10 - a01 + a00])
    # the method rests on bilinearity: check it at a fifth point
    r, v = 2.0, -3.0
    off = np.abs(np.asarray(A(r, v)) - (mats[0] + r * mats[1] + v * mats[2] + r * v * mats[3])).max()
    if not off <= 1e-9 * (1 + np.abs(mats).max()):
        raise RuntimeError(
            f"the loop's matrix is not bilinear in (r_e, v_d) (off by {off:.3g}): cannot certify"
        )
    return mats


def initial_parts(cfg: CertifyConfig) -> np.ndarray:
    """``(L0, Lc, Ls)`` with ``X_0 = (L0 + cos psi_e(0) Lc + sin psi_e(0) Ls) w``,
    ``w = (x_e, y_e, u_e, v_e, u_bar, v_bar, 1)(0)``: ``(u_bar, v_bar)`` the current in the
    reference's initial body frame, ``(u_c, v_c) = R(-psi_e) (u_bar, v_bar)``, ``v_d(0) = 0``."""
    k1, k2, r_d = float(cfg.gains.k1), float(cfg.gains.k2), cfg.r_d
    L = np.zeros((3, 9, 7))  # constant, cos, sin parts
    L[0, 0, 1] = 1.0  # y_e
    L[0, 1, 0], L[0, 1, 1] = 1.0, -k1  # z = x_e - k1 y_e - v_c / r_d
    L[1, 1, 5], L[2, 1, 4] = -1.0 / r_d, 1.0 / r_d  # v_c = cos v_bar - sin u_bar
    L[0, 2, 3] = 1.0  # v_e
    L[0, 3, 2] = 1.0  # z_u = u_e + k2 z
    L[:, 3] += k2 * L[:, 1]
    L[0, 4, 6], L[1, 4, 6] = -1.0, 1.0  # cos psi_e - 1
    L[2, 5, 6] = 1.0  # sin psi_e
    L[1, 6, 4], L[2, 6, 5] = 1.0, 1.0  # u_c = cos u_bar + sin v_bar
    L[1, 7, 5], L[2, 7, 4] = 1.0, -1.0  # v_c
    L[0, 8, 6] = 1.0
    return L


def position_map(cfg: CertifyConfig) -> np.ndarray:
    """``C`` with ``(x_e, y_e) = C X``."""
    C = np.zeros((2, 9))
    C[0, 0], C[0, 1], C[0, 7] = float(cfg.gains.k1), 1.0, 1.0 / cfg.r_d
    C[1, 0] = 1.0
    return C


def _rk4_stage_maps(H: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """For ``y' = H y``: the maps ``S_k`` from ``y_n`` to RK4's four stage states, and the step."""
    eye = np.eye(len(H))
    S1 = eye
    S2 = eye + h / 2 * H @ S1
    S3 = eye + h / 2 * H @ S2
    S4 = eye + h * H @ S3
    P = eye + h / 6 * H @ (S1 + 2 * S2 + 2 * S3 + S4)
    return np.stack([S1, S2, S3, S4]), P


def upstream(cfg: CertifyConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The heading's and the reference's RK4 values at every stage of every step.

    Returns ``(a, v_d, heading)``: ``a[n, k]`` (shape ``(n, 4, 2)``) with ``r_e = a[n, k] .
    (psi_e, r_e)(0)`` at stage ``k`` of step ``n``; ``v_d[n, k]``; and ``heading[n]`` (``(n+1, 2, 2)``),
    the map from ``(psi_e, r_e)(0)`` to ``(psi_e, r_e)`` at step ``n``.
    """
    n, h = cfg.steps
    k4 = float(cfg.gains.k4)
    veh = cfg.vehicle
    S, P = _rk4_stage_maps(np.array([[0.0, 1.0], [-1.0, -k4]]), h)
    vd_a = -veh.m11 / veh.m22 * cfg.u_d * cfg.r_d
    Sv, Pv = _rk4_stage_maps(np.array([[-veh.d22 / veh.m22, vd_a], [0.0, 0.0]]), h)
    heading = np.empty((n + 1, 2, 2))
    heading[0] = np.eye(2)
    w = np.empty((n + 1, 2))
    w[0] = (0.0, 1.0)
    for i in range(n):
        heading[i + 1] = P @ heading[i]
        w[i + 1] = Pv @ w[i]
    a = np.einsum("kj,njl->nkl", S[:, 1, :], heading[:-1])  # r_e row of each stage map
    v_d = np.einsum("kj,nj->nk", Sv[:, 0, :], w[:-1])
    return a, v_d, heading


# -- floating-point rounding (IEEE binary64, round to nearest) ---------------------------------

#: The largest magnitude allowed in the inputs of the majorants (see :data:`TINY`).
MAX_ENTRY = 2.0**30


def _exact_coeffs(cfg: CertifyConfig):
    """The engine's per-case constants (:func:`auvjax.systems.errorsystem.coeffs`) of ``cfg`` with
    the float parameters taken as exact reals (``fractions.Fraction``): what the engine's
    ``Coeffs`` would be in exact arithmetic. Checked against the engine's own floats."""
    from ..systems.disturbance import Disturbance

    F = lambda x: Fraction(float(x))  # noqa: E731
    veh = {k: F(v) for k, v in cfg.vehicle._asdict().items()}
    g = {k: F(v) for k, v in cfg.gains._asdict().items()}
    m11, m22, m33, d11, d22, d33 = (veh[k] for k in ("m11", "m22", "m33", "d11", "d22", "d33"))
    u_d, r_d = F(cfg.u_d), F(cfg.r_d)
    _, k = registry.paper().prepare(engine_columns(cfg), cfg.dt, np)
    exact = dict(
        u_d=u_d, r_d=r_d, inv_r_d=1 / r_d, vd_a=-(m11 / m22) * u_d * r_d, vd_b=d22 / m22,
        k1=g["k1"], k2=g["k2"], k3=g["k3"], k4=g["k4"],
        ctrl_m11=m11, ctrl_m22=m22, ctrl_m33=m33, ctrl_d11=d11, ctrl_d33=d33, ctrl_m11_m22=m11 - m22,
        pl_m22_m11=m22 / m11, pl_d11_m11=d11 / m11, pl_inv_m11=1 / m11, pl_m11_m22=m11 / m22,
        pl_d22_m22=d22 / m22, pl_dm_m33=(m11 - m22) / m33, pl_d33_m33=d33 / m33, pl_inv_m33=1 / m33,
    )  # fmt: skip
    for name, q in exact.items():  # the engine's constants are these, rounded (a changed formula fails)
        f = float(np.asarray(getattr(k, name)))
        if not abs(f - float(q)) <= 8 * U * abs(float(q)):
            raise RuntimeError(f"the engine's coefficient {name} = {f!r} is not {float(q)!r}: cannot certify")
    dist = Disturbance(*([Fraction(1)] + [Fraction(0)] * (len(Disturbance._fields) - 1)))
    return k._replace(**exact, est_a=Fraction(0), est_b=Fraction(0), dist=dist)


def exact_system_matrices(cfg: CertifyConfig) -> np.ndarray:
    """``(A00, Ar, Av, Arv)`` of :func:`system_matrices` in exact rational arithmetic: the engine's
    right-hand side (:func:`auvjax.systems.errorsystem.rhs`, the same code) evaluated on
    ``fractions.Fraction`` values at ``X = e_8`` and ``e_j + e_8`` (it is affine in X for fixed
    ``(r_e, v_d)``: its Jacobian's columns are differences, the last column its value at
    ``e_8``, as :func:`system_matrices` reads them) and the four corners of ``(r_e, v_d)`` in
    ``{0, 1}^2``. An object array
    ``(4, 9, 9)`` of Fractions."""
    k = _exact_coeffs(cfg)
    k1, k2 = k.k1, k.k2
    u_d, r_d = k.u_d, k.r_d

    def value(j, r_e, v_d):  # X' at X = e_j + e_8 (X = e_8 for j = 8)
        y_e, z, v_e, z_u, ch, s_e, u_c, v_c, one = (Fraction(int(i in (j, 8))) for i in range(9))
        x = ErrorState(
            x_e=z + k1 * y_e + v_c / r_d,
            y_e=y_e,
            c_e=ch + one,
            s_e=s_e,
            psi_e=Fraction(0),
            u=z_u - k2 * z + u_d * one,
            v=v_e + v_d * one,
            r=r_d + r_e,
            v_d=v_d,
            p_c=u_c,
            q_c=v_c,
        )  # fmt: skip  (to_engine's, exactly)
        dx, _ = rhs(x, k)
        dz = dx.x_e - k1 * dx.y_e - dx.q_c / r_d
        return [dx.y_e, dz, dx.v - dx.v_d, dx.u + k2 * dz, dx.c_e, dx.s_e, dx.p_c, dx.q_c, Fraction(0)]

    def A(r_e, v_d):  # the right-hand side is affine in X: its Jacobian's columns, and X' at e_8
        at = [value(j, Fraction(r_e), Fraction(v_d)) for j in range(9)]
        cols = [[p - q for p, q in zip(at[j], at[8], strict=True)] for j in range(8)] + [at[8]]
        return np.array([[cols[j][i] for j in range(9)] for i in range(9)], dtype=object)

    a00, a10, a01, a11 = A(0, 0), A(1, 0), A(0, 1), A(1, 1)
    return np.stack([a00, a10 - a00, a01 - a00, a11 - a10 - a01 + a00])


def matrix_rounding(cfg: CertifyConfig, mats: np.ndarray | None = None) -> np.ndarray:
    """An entrywise upper bound ``(4, 9, 9)`` of ``|mats - exact|``: the float system matrices
    (:func:`system_matrices`, read off the engine's float right-hand side) against the exact ones
    of the model with the float parameters as exact reals (:func:`exact_system_matrices`)."""
    mats = system_matrices(cfg) if mats is None else np.asarray(mats)
    exact = exact_system_matrices(cfg)
    return np.array(
        [_up_float(abs(Fraction(float(f)) - q)) for f, q in zip(mats.ravel(), exact.ravel(), strict=True)]
    ).reshape(mats.shape)


def _exact_rk4_maps(H, h: Fraction):
    """:func:`_rk4_stage_maps` in exact arithmetic (``H`` a 2 x 2 list of Fractions): ``(S, P)``."""

    def mul(A, B):
        return [[A[i][0] * B[0][j] + A[i][1] * B[1][j] for j in range(2)] for i in range(2)]

    def add(A, B, c=Fraction(1)):
        return [[A[i][j] + c * B[i][j] for j in range(2)] for i in range(2)]

    eye = [[Fraction(1), Fraction(0)], [Fraction(0), Fraction(1)]]
    S1 = eye
    S2 = add(eye, mul(H, S1), h / 2)
    S3 = add(eye, mul(H, S2), h / 2)
    S4 = add(eye, mul(H, S3), h)
    tot = add(add(add(S1, S2, Fraction(2)), S3, Fraction(2)), S4)
    P = add(eye, mul(H, tot), h / 6)
    return [S1, S2, S3, S4], P


def _enclose_linear_recursion(S: np.ndarray, P: np.ndarray, dS: np.ndarray, dP: np.ndarray, x0, n: int):
    """Midpoint-radius enclosure of ``x_{i+1} = P x_i`` (``x0`` exact, ``(2, c)``) and of the stage
    values ``S_k x_i``, where the exact maps are within ``dP``, ``dS`` of the float ``P``, ``S``.
    Returns ``(x, rad_x, s, rad_s)``: ``x`` as float RK4 computes it (``x_{i+1} = fl(P x_i)``),
    ``|exact - x| <= rad_x``; ``s[i, k] = fl(S_k x_i)``, ``|exact - s| <= rad_s``.

    ``|P_ex x_ex - fl(P x)| <= (|P| + dP) |x_ex - x| + dP |x| + gamma_2 |P| |x|`` (the float
    product's error, inner dimension 2), all nonnegative and raised by :func:`up`."""
    x = np.empty((n + 1, *np.shape(x0)))
    r = np.zeros_like(x)
    x[0] = x0
    aP, eP = np.abs(P) + dP, dP + gamma(2) * np.abs(P)
    for i in range(n):
        x[i + 1] = P @ x[i]
        r[i + 1] = up(aP @ r[i] + eP @ np.abs(x[i]), 8) + TINY
    s = np.einsum("kij,njl->nkil", S, x[:-1])
    rs = np.einsum("kij,njl->nkil", np.abs(S) + dS, r[:-1]) + np.einsum(
        "kij,njl->nkil", dS + gamma(2) * np.abs(S), np.abs(x[:-1])
    )
    return x, r, s, up(rs, 8) + TINY


def _contracting_radius(P: np.ndarray, Px, dP: np.ndarray, x: np.ndarray) -> np.ndarray | None:
    """The enclosure of :func:`_enclose_linear_recursion`'s ``x`` (its floats ``x_{i+1} = fl(P
    x_i)``, ``x_0`` exact) in a basis ``V`` where the exact step contracts: ``e_i = x_exact - x_i``
    has ``e_{i+1} = P_ex e_i + delta_i``, ``|delta_i| <= dP |x_i| + gamma_2 |P| |x_i|``; with ``f =
    V^-1 e`` (``V^-1`` exact, Fractions), ``||f_{i+1}|| <= q ||f_i|| + || |V^-1| |delta_i| ||``, ``q
    >= ||V^-1 P_ex V||_2`` (exact matrix, its float's closed-form norm raised), and ``|e_i| <= |V|
    ||f_i||`` row by row. Entrywise recursions grow as ``|P|``'s powers do (a rotation's do); this
    one decays as ``P`` does. ``None`` where no contracting ``V`` is found (``q >= 1``)."""
    try:
        V, _ = _modal(P)
    except StopIteration:  # (no conjugate pair found: no basis)
        return None
    Vx = [[Fraction(float(V[i, j])) for j in range(2)] for i in range(2)]
    det = Vx[0][0] * Vx[1][1] - Vx[0][1] * Vx[1][0]
    if det == 0:
        return None
    Vi = [[Vx[1][1] / det, -Vx[0][1] / det], [-Vx[1][0] / det, Vx[0][0] / det]]
    mul = lambda A, B: [[A[i][0] * B[0][j] + A[i][1] * B[1][j] for j in range(2)] for i in range(2)]  # noqa: E731
    M = mul(mul(Vi, Px), Vx)
    Mf = np.array([[float(m) for m in row] for row in M])
    q = up(up(float(_norm2x2_np(Mf)), 16) + up(float(_radius_of(Mf, M).sum()), 4), 1)
    if not q < 1:
        return None
    absVi = np.array([[_up_float(abs(v)) for v in row] for row in Vi])
    rowV = up(np.sqrt(np.sum(V**2, axis=1)), 4)  # (2,) ||V[k, :]||_2
    delta = up(np.einsum("ij,njl->nil", dP + gamma(2) * np.abs(P), np.abs(x)), 4)  # (n+1, 2, c)
    src = up(np.sqrt(np.sum(up(np.einsum("ij,njl->nil", absVi, delta), 2) ** 2, axis=1)), 4) + TINY_NORM
    f = np.zeros((len(x), x.shape[-1]))
    for i in range(len(x) - 1):
        f[i + 1] = up(q * f[i] + src[i], 2) + TINY
    return up(rowV[None, :, None] * f[:, None, :], 1)


def upstream_enclosure(cfg: CertifyConfig) -> dict:
    """Rigorous enclosures of :func:`upstream`'s values: the exact RK4 recursion of the heading
    (``H = [[0, 1], [-1, -k4]]``) and of ``v_d`` (``[[-d22/m22, -(m11/m22) u_d r_d], [0, 0]]`` on
    ``(v_d, 1)``) with the float parameters and the step ``h`` as exact reals, against the float
    values ``upstream`` returns: ``a_rad`` ``(n, 4, 2)`` with ``|a_exact - a| <= a_rad`` and
    ``v_rad`` ``(n, 4)`` likewise for ``v_d``, ``heading_rad`` ``(n + 1, 2, 2)``. The exact
    stage maps ``S_k``, ``P`` are computed with Fractions, their floats' distance bounded; the
    recursions are enclosed by :func:`_enclose_linear_recursion` (midpoint-radius, raised)."""
    n, h = cfg.steps
    hf = Fraction(h)
    veh = cfg.vehicle
    F = lambda x: Fraction(float(x))  # noqa: E731
    a, v_d, heading = upstream(cfg)
    k4 = float(cfg.gains.k4)
    # the heading: the same floats as upstream's
    S, P = _rk4_stage_maps(np.array([[0.0, 1.0], [-1.0, -k4]]), h)
    Sx, Px = _exact_rk4_maps([[Fraction(0), Fraction(1)], [Fraction(-1), -F(k4)]], hf)
    x, rx, _, _ = _enclose_linear_recursion(S, P, _radius_of(S, Sx), _radius_of(P, Px), np.eye(2), n)
    contracting = _contracting_radius(P, Px, _radius_of(P, Px), x)
    if contracting is not None:  # the smaller of two enclosures of the same exact values
        rx = np.minimum(rx, contracting)
    rad_heading = rx + np.abs(x - heading)  # (the same floats; any difference is carried)
    Sr, dSr = S[:, 1, :], _radius_of(S, Sx)[:, 1, :]
    a_mid = np.einsum("kj,njl->nkl", Sr, heading[:-1])
    a_rad = np.einsum("kj,njl->nkl", np.abs(Sr) + dSr, rad_heading[:-1]) + np.einsum(
        "kj,njl->nkl", dSr + gamma(2) * np.abs(Sr), np.abs(heading[:-1])
    )
    a_rad = up(a_rad, 8) + TINY + np.abs(a_mid - a)
    # v_d: the state (v_d, 1), v_d(0) = 0
    m11, m22, d22 = F(veh.m11), F(veh.m22), F(veh.d22)
    vd_a = -float(veh.m11) / float(veh.m22) * cfg.u_d * cfg.r_d
    Sv, Pv = _rk4_stage_maps(np.array([[-float(veh.d22) / float(veh.m22), vd_a], [0.0, 0.0]]), h)
    Hv = [[-d22 / m22, -(m11 / m22) * F(cfg.u_d) * F(cfg.r_d)], [Fraction(0), Fraction(0)]]
    Svx, Pvx = _exact_rk4_maps(Hv, hf)
    _, _, s, rs = _enclose_linear_recursion(
        Sv, Pv, _radius_of(Sv, Svx), _radius_of(Pv, Pvx), np.array([[0.0], [1.0]]), n
    )
    v_rad = rs[:, :, 0, 0] + np.abs(s[:, :, 0, 0] - v_d)
    return {"a_rad": a_rad, "v_rad": v_rad, "heading_rad": rad_heading}


# -- the deviation bound's basis and blocks ---------------------------------------------------


def _modal(A: np.ndarray) -> tuple[np.ndarray, list[list[int]]]:
    """A real modal basis of ``A`` (columns), complex pairs as ``[a, b]`` with ``a`` orthogonal to
    ``b``, and the index groups of its modes."""
    lam, V = np.linalg.eig(A)
    cols, groups, done = [], [], set()
    for i in np.argsort(-lam.real):
        if i in done:
            continue
        if abs(lam[i].imag) < 1e-12 * max(1.0, abs(lam[i])):
            v = V[:, i].real
            cols.append(v / np.linalg.norm(v))
            groups.append([len(cols) - 1])
            done.add(i)
            continue
        j = next(
            j for j in range(len(lam)) if j not in done and j != i and abs(lam[j] - lam[i].conj()) < 1e-9
        )
        v = V[:, i] if lam[i].imag > 0 else V[:, j]
        a, b = v.real, v.imag
        theta = 0.5 * math.atan2(-2 * a @ b, a @ a - b @ b)
        a, b = a * math.cos(theta) - b * math.sin(theta), a * math.sin(theta) + b * math.cos(theta)
        scale = np.linalg.norm(a)
        cols += [a / scale, b / scale]
        groups.append([len(cols) - 2, len(cols) - 1])
        done |= {i, j}
    return np.stack(cols, axis=1), groups


def basis(cfg: CertifyConfig, A00: np.ndarray, steady: bool = False) -> tuple[np.ndarray, list[list[int]]]:
    """``(T, blocks)``: the change of basis of X for the deviation bound and its blocks (each of
    at most two coordinates).

    ``modal``: the position loop's real modal basis at ``r_e = 0`` (its modes as blocks), the
    carriers ``(cos psi_e - 1, sin psi_e)`` and ``(u_c, v_c)`` as 2-blocks; ``modal-box``: the same
    basis, every coordinate its own block (boxes); ``identity``: X itself, boxes. A modal basis
    conditioned worse than :data:`MAX_COND` (a nearly defective loop) is replaced by X itself with
    the position loop in two 2-blocks (sound, looser). ``steady``: the position loop's coordinates
    measured from its steady state ``x = Z n`` (:func:`limit`), ``T = [[T_x, Z], [0, I]]``: once the
    heading has converged the loop is block diagonal in it, so its remainder no longer feeds the
    position loop through the current (tighter late, looser in the first seconds; :func:`tubes`
    takes the smaller of the two at every step).
    """
    T = np.eye(9)
    groups: list[list[int]] = [[0], [1], [2], [3]]
    if cfg.basis != "identity":
        T4, groups = _modal(A00[:4, :4])
        if not np.linalg.cond(T4) < MAX_COND:  # (nearly) defective: fall back to X itself, 2-blocks
            T4, groups = np.eye(4), [[0, 1], [2, 3]]
        T[:4, :4] = T4
        if steady:  # the position loop's coordinates measured from its steady state x = Z n
            T[:4, 4:] = limit(cfg)["Z"]
    rest = [[4, 5], [6, 7], [8]]
    blocks = groups + rest
    if cfg.basis != "modal":
        blocks = [[i] for b in blocks for i in b]
    return T, blocks


def _padded_index(blocks: list[list[int]]) -> np.ndarray:
    """``(n_blocks, 2)`` indices into a 10-vector whose last entry is 0 (the padding)."""
    return np.array([b + [9] * (2 - len(b)) for b in blocks])


def _norm2x2(M):
    """Spectral norms of a batch of 2 x 2 matrices (closed form without cancellation):
    ``sigma_max = (hypot(a + d, c - b) + hypot(a - d, b + c)) / 2``. (The form through
    ``s^2 - 4 det^2`` lost half the digits where the two singular values nearly coincide, as for
    the scaled rotation of a complex pair's modal block: 2e-9 relative, above :data:`MARGIN`.)"""
    a, b, c, d = M[..., 0, 0], M[..., 0, 1], M[..., 1, 0], M[..., 1, 1]
    return 0.5 * (jnp.hypot(a + d, c - b) + jnp.hypot(a - d, b + c))


def _norm2x2_np(M: np.ndarray) -> np.ndarray:
    """:func:`_norm2x2` in NumPy float64 on the host (``np.hypot``: glibc's, within 1 ulp)."""
    M = np.asarray(M, float)
    a, b, c, d = M[..., 0, 0], M[..., 0, 1], M[..., 1, 0], M[..., 1, 1]
    return 0.5 * (np.hypot(a + d, c - b) + np.hypot(a - d, b + c))


def _blocks_of(M, idx):
    """Block matrix ``(nb, nb, 2, 2)`` of a 9 x 9 matrix (zero-padded)."""
    Mp = jnp.pad(M, ((0, 1), (0, 1)))
    return Mp[idx[:, None, :, None], idx[None, :, None, :]]


def _col_norms(M, idx):
    """Per block and column: the 2-norm of a 9 x m matrix's block rows, ``(nb, m)``."""
    Mp = jnp.pad(M, ((0, 1), (0, 0)))
    return jnp.sqrt(jnp.sum(Mp[idx] ** 2, axis=1))


# -- support functions ------------------------------------------------------------------------


def _arc_gap(theta, lo, hi):
    """Angular distance from ``theta`` to the arc ``[lo, hi]`` (0 inside; ``hi - lo >= 2 pi``: 0)."""
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    delta = jnp.abs(jnp.mod(theta - mid + jnp.pi, TWO_PI) - jnp.pi)
    return jnp.where(half >= jnp.pi, 0.0, jnp.clip(delta - half, 0.0, jnp.pi))


def arc_support(gx, gy, lo, hi):
    """``max g . (cos phi, sin phi)`` over ``phi`` in ``[lo, hi]``."""
    return jnp.hypot(gx, gy) * jnp.cos(_arc_gap(jnp.arctan2(gy, gx), lo, hi))


def arc_support_rigorous(gx, gy, lo: float, hi: float):
    """An upper bound of :func:`arc_support` without XLA's ``arctan2``/``cos`` (whose accuracy is
    not documented): ``phi -> g . e(phi)`` is ``|g| cos(phi - theta)``, unimodal on the circle, so
    over an arc (shorter than the circle) its maximum is ``|g|`` where ``theta`` is in the arc and
    the larger endpoint value where it is not. ``e`` at the middle and the ends are computed on
    the host by glibc (within 4 ulp: ``|e~ - e| <= 2^-48``); "outside" is decided only with a
    margin of ``1e-12 |g|`` beyond what the rounding can move ``g . e_mid`` and ``|g| cos(half)``
    (and ``|g|`` is taken otherwise), and the endpoint values get ``2^-46 (|gx| + |gy|)``."""
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    if half >= math.pi:
        return up(jnp.hypot(gx, gy), 8)
    em, el, eh = ((math.cos(t), math.sin(t)) for t in (mid, lo, hi))
    norm = jnp.hypot(gx, gy)
    outside = gx * em[0] + gy * em[1] < norm * (math.cos(half) - 1e-12 - 8 * U * (abs(lo) + abs(hi)))
    ends = jnp.maximum(gx * el[0] + gy * el[1], gx * eh[0] + gy * eh[1]) + 2.0**-46 * (
        jnp.abs(gx) + jnp.abs(gy)
    )
    return jnp.where(outside, ends, up(norm, 8))


def support(g, cfg: CertifyConfig, speeds=None, rigorous: bool = False):
    """Support function of the set of ``w``: ``max g . w`` (last axis of g: 7), over the box
    ``|x_e|, |y_e| <= A``, ``|u_e|, |v_e| <= W``, the currents ``V (cos phi, sin phi)`` with ``V``
    in ``[0, vc_max]`` and ``phi = beta - psi_d0``, ``beta`` in ``[beta_min, beta_max]``, and 1.
    ``speeds`` (k,): the same for each of these largest speeds instead (a last axis of k).
    ``rigorous``: a partial arc by :func:`arc_support_rigorous` (the rest is exact arithmetic on
    ``g``: its rounding is the caller's to bound, :func:`_tube_in`)."""
    A, W = cfg.pos_box, cfg.vel_box
    h = (
        g[..., 6]
        + A * (jnp.abs(g[..., 0]) + jnp.abs(g[..., 1]))
        + W * (jnp.abs(g[..., 2]) + jnp.abs(g[..., 3]))
    )
    if cfg.full_circle:
        cur = jnp.hypot(g[..., 4], g[..., 5])
    else:
        lo, hi = cfg.beta_min - cfg.psi_d0, cfg.beta_max - cfg.psi_d0
        if rigorous:  # the float lo, hi widened to contain the exact arc (a larger arc: a larger support)
            wide = 4 * U * (abs(cfg.beta_min) + abs(cfg.beta_max) + 2 * abs(cfg.psi_d0))
            cur = jnp.maximum(arc_support_rigorous(g[..., 4], g[..., 5], lo - wide, hi + wide), 0.0)
        else:
            cur = jnp.maximum(arc_support(g[..., 4], g[..., 5], lo, hi), 0.0)
    if speeds is None:
        return h + cfg.vc_max * cur
    return h[..., None] + speeds * cur[..., None]


def weights(cfg: CertifyConfig, speeds=None) -> np.ndarray:
    """The largest ``|w_j|`` (7,), or ``(k, 7)`` for each of the largest ``speeds``."""
    A, W = cfg.pos_box, cfg.vel_box
    V = np.atleast_1d(cfg.vc_max if speeds is None else np.asarray(speeds, float))
    w = np.stack([np.full_like(V, x) for x in (A, A, W, W)] + [V, V, np.ones_like(V)], axis=-1)
    return w[0] if speeds is None else w


# -- interval RK4 and the per-cell scan --------------------------------------------------------


def step_matrix(stage_A, h):
    """RK4's step matrix for ``X' = A_k X`` with the four stage matrices ``stage_A`` (4, 9, 9):
    ``k1 = A1 X``, ``k2 = A2 (X + h/2 k1)``, ``k3 = A3 (X + h/2 k2)``, ``k4 = A4 (X + h k3)``."""
    eye = jnp.eye(stage_A.shape[-1])
    K1 = stage_A[0]
    K2 = stage_A[1] @ (eye + h / 2 * K1)
    K3 = stage_A[2] @ (eye + h / 2 * K2)
    K4 = stage_A[3] @ (eye + h * K3)
    return eye + h / 6 * (K1 + 2 * K2 + 2 * K3 + K4)


def stage_matrices(r_e, v_d, mats):
    """``A(r_e, v_d)`` at RK4's four stages (4, 9, 9)."""
    r, v = r_e[:, None, None], v_d[:, None, None]
    return mats[0] + r * mats[1] + v * mats[2] + r * v * mats[3]


def second_order(r_c, rho, v_d, mats, h):
    """An entrywise bound on the terms of second and higher order in the stage deviations
    ``|delta_k| <= rho_k`` of RK4's step matrix about the stage values ``r_c``.

    The step matrix is multilinear in the stage matrices, each affine in its ``r_e``: with every
    factor replaced by its absolute value and the deviations by ``s rho_k |dA/dr_e|``, the
    polynomial ``F(s)`` has nonnegative coefficients and the terms of order >= 2 sum to at most
    ``F''(1) / 2``."""
    Ac = jnp.abs(stage_matrices(r_c, v_d, mats))
    B = jnp.abs(mats[1] + v_d[:, None, None] * mats[3]) * rho[:, None, None]
    F = lambda s: step_matrix(Ac + s * B, h)  # noqa: E731
    return 0.5 * jax.jacfwd(jax.jacfwd(F))(1.0)


def cells(cfg: CertifyConfig) -> tuple[np.ndarray, np.ndarray]:
    """Centres ``(n_cells, 2)`` of the heading box's cells and their half-widths ``(2,)``."""
    npsi, nr = (int(p) for p in cfg.partitions)
    P, W = cfg.psi_box, cfg.vel_box
    cp = -P + (2 * np.arange(npsi) + 1) * P / npsi
    cr = -W + (2 * np.arange(nr) + 1) * W / nr
    centres = np.stack(np.meshgrid(cp, cr, indexing="ij"), axis=-1).reshape(-1, 2)
    return centres, np.array([P / npsi, W / nr])


@dataclass(frozen=True)
class Tube:
    """A certified tube: ``bound[n] >= |(x_e, y_e)|`` over ``[t[n-1], t[n]]`` (``t[0]`` alone for
    ``n = 0``) for every case, of the ODE and at the step times of RK4 (with ``ode``; else RK4's
    steps only), ``at_steps[n]`` at ``t[n]``, and the parts of ``at_steps``."""

    t: np.ndarray
    bound: np.ndarray
    centre: np.ndarray  # the exact-in-w part of the cell that sets the bound
    deviation: np.ndarray  # its heading remainder
    cells: int
    seconds: float
    after: float = math.inf  # a bound at every step from t_final on, for ever (:func:`forever`)
    at_steps: np.ndarray | None = None  # the bound at the step times t[n] (bound: on [t[n-1], t[n]])
    ode: bool = False  # whether it encloses the ODE (at and between the steps) as well as RK4's steps
    rounding: bool = True  # whether floating-point rounding is enclosed (tube(..., rounding=False): not)

    @property
    def covers(self) -> list[str]:
        """What this tube's guarantee covers, by name, of :data:`GUARANTEES`."""
        held = {"rk4-steps": True, "ode": self.ode, "rounding": self.rounding}
        held["for-ever"] = math.isfinite(self.after)
        return [g for g in GUARANTEES if held[g]]

    def window(self, tail: float) -> float:
        """The bound's maximum over the last ``tail`` seconds (the steps from :func:`tail_start`)."""
        return float(self.bound[tail_start(self.t[-1], tail, self.t[1] - self.t[0]) :].max())

    def ultimate(self, tail: float) -> float:
        """A bound at every step from ``t_final - tail`` on, for ever: the larger of the window's
        (:meth:`window`) and the invariant set's after ``t_final`` (inf where that is not shown)."""
        return max(self.window(tail), float(self.after))


def tail_start(t_final: float, tail: float, h: float) -> int:
    """The first step of the tail window: the first ``n`` with ``n h >= t_final - tail``."""
    return max(0, math.ceil((t_final - tail) / h - 1e-9))


def tube(cfg: CertifyConfig, ode: bool = True, rounding: bool = True) -> Tube:
    """The certified tube of ``cfg`` (see the module's docstring); ``ode=False``: of the RK4
    steps only (no truncation error, no times between steps); ``rounding=False``: the float
    model's tube as if computed exactly (no rounding enclosed, for comparison)."""
    return tubes(cfg, (cfg.vc_max,), ode=ode, rounding=rounding)[0]


def tubes(
    cfg: CertifyConfig, speeds, progress: bool = False, ode: bool = True, rounding: bool = True
) -> list[Tube]:
    """The tubes of ``cfg`` with each of ``speeds`` as the largest current, in one pass: only the
    support function and the remainder's weights depend on the speed (the loop is linear in the
    current), so the propagation is shared. ``seconds`` is the whole pass's; ``progress``: a bar
    over the heading cells, with its estimate of the time left."""
    cfg.validate()
    for V in speeds:
        _replace(cfg, vc_max=float(V)).validate()
    t0 = time.perf_counter()
    with jax.enable_x64(True):
        t, interval, total, cen, dev, n_cells, after = _tube(
            cfg, np.asarray(speeds, float), progress, ode, rounding
        )
    seconds = time.perf_counter() - t0
    return [
        Tube(t, interval[i], cen[i], dev[i], n_cells, seconds, float(after[i]), total[i], ode, rounding)
        for i in range(len(speeds))
    ]


class Rounding(NamedTuple):
    """What rounding outside :func:`propagate` leaves for the remainder to absorb: the distance of
    the float inputs from the exact model's (:func:`upstream_enclosure`, :func:`matrix_rounding`)."""

    a_rad: jnp.ndarray  # (n, 4, 2): |a_exact - a|, the heading's RK4 stage coefficients
    v_rad: jnp.ndarray  # (n, 4): |v_exact - v|, v_d's RK4 stage values
    dmats: jnp.ndarray  # (4, m, m): |mats_exact - mats|


class Linear(NamedTuple):
    """A linear system with one uncertain scalar coefficient, ``X' = A(r, v) X``,
    ``A(r, v) = mats[0] + r mats[1] + v mats[2] + r v mats[3]``, in RK4's discretisation: ``r``
    at stage ``k`` of step ``n`` is ``a[n, k] . y`` for the cell's parameter ``y`` (2,), ``v``
    known (``v[n, k]``). ``rounding``: the model is the exact one these floats approximate
    (:class:`Rounding`), and :func:`propagate` encloses its own rounding too."""

    mats: jnp.ndarray  # (4, m, m)
    a: jnp.ndarray  # (n, 4, 2)
    v: jnp.ndarray  # (n, 4)
    h: float
    defect: jnp.ndarray | None = None  # (n, m, m): added to the second-order bound (the ODE's Delta_n)
    rounding: Rounding | None = None


def _flush(M: np.ndarray) -> np.ndarray:
    """``M`` with entries below ``2^-200 max |M|`` set to zero (a basis is any matrix: what matters
    is that its computed inverse's defect is bounded, :func:`coordinates`)."""
    M = np.array(M, float)
    M[np.abs(M) < 2.0**-200 * np.abs(M).max()] = 0.0
    return M


def coordinates(T: np.ndarray, rounding: bool = True) -> tuple[np.ndarray, np.ndarray, float]:
    """``(T, S, w)``: the coordinates the remainder is bounded in are ``S X``, ``S`` the computed
    inverse of the basis ``T`` taken as an exact matrix, and ``T`` only approximates ``S^-1``:
    ``S^-1 = T (I - R)^-1``, ``R = I - S T``, so ``S^-1 = T + T W`` with ``||W||_2 <= w = r / (1 -
    r)``, ``r >= ||R||_F`` bounded rigorously (the float ``I - S T`` plus ``gamma_10 (I + |S| |T|)``).
    A block norm of ``S M S^-1`` is then at most that of ``S M T`` plus ``||S M T||_2 w``. Without
    ``rounding``: ``S = T^-1`` as computed, ``w = 0`` (the float model as if exact)."""
    S = np.linalg.inv(T)
    if not rounding:
        return T, S, 0.0
    T, S = _flush(T), _flush(S)
    if not max(np.abs(T).max(), np.abs(S).max()) <= MAX_ENTRY:
        raise RuntimeError("the basis or its inverse has entries above MAX_ENTRY: cannot certify")
    eye = np.eye(len(T))
    R = eye - S @ T
    Rb = np.abs(R) + gamma(10) * (eye + up(np.abs(S) @ np.abs(T), 9))
    r = up(float(np.sqrt(np.sum(up(Rb, 2) ** 2))), 90) + TINY_NORM
    if not r < 0.5:
        raise RuntimeError(f"the basis' computed inverse is off by {r:.3g} (||I - S T||_F): cannot certify")
    return T, S, up(r * (1 + 2 * r), 3)


def position_blocks(
    C: np.ndarray, T: np.ndarray, blocks, w: float = 0.0, rigorous: bool = True
) -> np.ndarray:
    """Per block ``b``: an upper bound of ``||C S^-1[:, b]||_2`` (:func:`coordinates`), so that
    ``|C E| <= sum_b c_b ||(S E)_b||``. ``C S^-1 = C T + C T W``: the float ``C T``'s block norm
    (:func:`_norm2x2`, raised), ``gamma_12`` times its block of ``|C| |T|`` (the product's error and
    ``C``'s own: its ``1 / r_d`` is rounded) and ``|| |C| |T| ||_F w``.

    (The directions ``d_i`` of the support function are ``(cos, sin)`` of the float angles
    ``fl(2 pi i / D)`` by glibc, within 4 ulp of unit vectors at those angles, so ``|d_i - e_i| <=
    2^-48``; the float angles are within ``1e-14`` of ``2 pi i / D``, so every unit vector is within
    ``pi / D + 1e-14`` of some ``e_i``, and ``|p| <= max_i d_i . p / (cos(pi / D) - 1e-13 -
    2^-48)``: the ``inflate`` of :func:`_tube_in`.)"""
    if not rigorous:
        return np.array([np.linalg.norm(C @ T[:, b], 2) for b in blocks])
    CT = C @ T
    absCT = up(np.abs(C) @ np.abs(T), 9)
    fro = up(float(np.sqrt(np.sum(absCT**2))), 40) + TINY_NORM
    out = []
    for b in blocks:
        M = np.zeros((len(C), 2))
        M[:, : len(b)] = CT[:, b]
        nb = up(float(_norm2x2_np(M)), 16) if len(C) == 2 else verified.norm2_up(M)
        out.append(up(nb + gamma(12) * up(float(absCT[:, b].sum()), 4) + fro * w * (1 + 1e-3), 4) + TINY)
    return np.array(out)


def covering_half(cfg: CertifyConfig, half: np.ndarray) -> np.ndarray:
    """Half-widths with which the float cells of :func:`cells` cover the box exactly: each float
    centre ``fl(-P + fl(fl((2i + 1) P) / n))`` is within ``gamma_3 2 P <= 8 u P`` of the exact
    one, and the float ``P / n`` within ``u`` of its value."""
    return up(half, 2) + 10 * U * np.array([cfg.psi_box, cfg.vel_box])


def initial_remainder(Lp: np.ndarray, half: np.ndarray, rigorous: bool = True) -> np.ndarray:
    """An entrywise bound ``(9, 7)`` of ``X_0(y) - (Psi_0 + J_0 dy)`` over the cell:
    ``|cos(p0 + d) - cos p0 + sin(p0) d| <= d^2 / 2``, and likewise for sin; with ``rigorous``
    also the computed ``cos p0``, ``sin p0`` (Python's ``math``, glibc's: within 1 ulp on x86_64
    by the glibc manual's "Known Maximum Errors in Math Functions"; 4 ulp, ``2^-50``, allowed),
    ``L``'s entries (within ``gamma_2``: ``k2 k1``, ``k2 / r_d``) and the sums forming ``Psi_0``,
    ``J_0`` (``gamma_3``): ``gamma_32 (1 + half_psi) (|L0| + |Lc| + |Ls|)`` covers them all."""
    E0 = 0.5 * half[0] ** 2 * (np.abs(Lp[1]) + np.abs(Lp[2]))
    if rigorous:
        E0 = up(up(E0, 4) + gamma(32) * (1 + half[0]) * np.abs(Lp).sum(axis=0), 4)
    return E0


def initial_model(Lp, E0, absS, idx, cs, rigorous: bool = True):
    """``(Psi_0, J_0, eps_0)`` of the cell with ``(cos, sin)`` of its centre's ``psi_e`` ``cs``:
    ``X_0 = L(psi_e) w`` (:func:`initial_parts`) and its derivative in ``psi_e``; ``eps_0`` the
    block norms of ``|S| E0``'s columns (raised, with ``rigorous``)."""
    Psi0 = jnp.asarray(Lp[0]) + cs[0] * Lp[1] + cs[1] * Lp[2]
    J0 = jnp.stack([-cs[1] * Lp[1] + cs[0] * Lp[2], jnp.zeros(Lp.shape[1:])])
    eps0 = _col_norms(absS @ E0, idx)
    if rigorous:
        eps0 = up(eps0, 16) + TINY_NORM
    return Psi0, J0, eps0


def _second_order_at(Ac, B, h):
    """``F''(1) / 2`` for ``F(s) = step_matrix(Ac + s B)`` (see :func:`second_order`)."""
    F = lambda s: step_matrix(Ac + s * B, h)  # noqa: E731
    return 0.5 * jax.jacfwd(jax.jacfwd(F))(1.0)


def propagate(sys: Linear, centre, half, Psi0, J0, eps0, T, blocks, emit, final: bool = False, emit_xs=None):
    """A first-order Taylor model of ``Phi_n(y) Psi_0(y)`` over the cell ``|y - centre| <= half``.

    Carries the centre's ``Psi_n``, its derivatives ``J_n`` (2, m, k) in ``y`` and a bound
    ``eps_n`` (blocks x k) on the block 2-norms (in the basis ``T``) of the remainder's columns:
    ``Psi_n(y) = Psi_n + J_n (y - centre) + E_n``. With ``P_n(y) = P_n + P'_n dy + Q_n`` (``Q_n``
    bounded by :func:`second_order`), ``E_{n+1} = P_n E_n + P'_n dy (J_n dy + E_n) + Q_n (Psi_n +
    J_n dy + E_n)``, so ``eps_{n+1} = (N + N1 + N2) eps_n + N1 psi^J_n + N2 (psi_n + psi^J_n)`` with
    ``N``, ``N1``, ``N2`` the block norms of ``P_n``, ``|P'_n| half`` and ``Q_n``. Returns
    ``emit(Psi_n, J_n, eps_n)`` stacked over ``n = 0 .. n_steps`` (with ``final``, and the last
    ``(Psi_n, J_n, eps_n)``). With ``sys.defect`` (an entrywise bound ``Delta_n`` of ``|Phi_n - P_n|``,
    another map the model must enclose, :func:`ode_defect`) ``Q_n + Delta_n`` stands for ``Q_n``:
    the model then encloses both ``P_n``'s and ``Phi_n``'s products. ``emit_xs``: per-step inputs of
    ``emit`` (leading axis ``n_steps + 1``), passed as its fourth argument.

    **Rounding** (``sys.rounding``; ``T`` then as :func:`coordinates` returns it, ``eps`` in its
    ``S`` coordinates). The centre ``Psi_n`` and derivative ``J_n`` need not be the exact values:
    any computed matrices are fine as long as ``eps`` covers the difference, and ``Q_n`` is
    multiplied by ``psi_n + psi^J_n + eps_n >=`` the block norms of every ``X_n`` of the cell. So
    ``Q_n`` also takes, entrywise (each a majorant evaluated in floats and raised by :func:`up`):

    - the products' rounding: ``|fl(P Psi) - P Psi| <= gamma_9 |P| |Psi|`` and ``|fl(P J_i + P'_i
      Psi) - (P J_i + P'_i Psi)| <= gamma_10 (|P| |J_i| + |P'_i| |Psi|)``, i.e. ``gamma_10 (|P| +
      sum_i half_i |P'_i|)`` on ``|Psi| + sum_i half_i |J_i|``;
    - the step matrix's: with ``A~`` the computed stage matrices, the exact model's are ``A~ +
      D1 + D0``, ``D1 = (a dy) (Ar + v Arv)`` (linear in ``dy``), ``|D0| <= Dd``: the exact matrices'
      distance (``dmats`` at the largest ``|r|, |v|``), the stage values' (``|a_exact y - (r_c +
      a dy)| <= a_rad |y| + gamma_2 |a| |centre|``, ``v_rad``) and ``A~``'s own rounding
      (``gamma_6 (|A00| + |r| |Ar| + |v| |Av| + |r v| |Arv|)``). The step matrix is multilinear in
      the stage matrices with nonnegative coefficients, so ``|step(A~ + D1 + D0) - step(A~ +
      D1)| <= step'(X)[Dd]`` with ``X = |A~| + |D1| + Dd`` (convexity of the majorant), the
      second-order part in ``D1`` about ``A~`` is the existing bound at ``|A~|``, ``|fl(step(A~))
      - step(A~)| <= gamma_64 step(|A~|)`` (a program of depth 40: Higham's Lemma 3.3), and the
      computed tangents ``P'_i`` are within ``gamma_132 step'(|A~|)[rho (|Ar| + |v| |Arv|)]`` (their
      program, depth at most 80, and the tangent stage matrices' ``gamma_3``) of the exact
      derivatives, once summed with ``half_i``;
    - the block norms ``N``, ``N1`` of the float ``S M T`` get ``gamma_18`` times the block sums of
      ``|S| |M| |T|`` (the products' error), :func:`_norm2x2`'s own rounding (depth 8, raised) and
      ``||S M T|| w`` (:func:`coordinates`); ``N2`` is monotone in ``|S| Q |T|``; ``psi``, ``psi^J``
      get ``gamma_9`` times the block sums of ``|S| |Psi|``; the recursion for ``eps`` is a sum of
      products of nonnegative numbers, raised at every step, so the computed ``eps_n`` is at least
      the exact recursion's value (induction). :data:`TINY` per step covers underflow.
    """
    rnd = sys.rounding
    T, Tinv, w_T = coordinates(T, rnd is not None)
    idx = jnp.asarray(_padded_index(blocks))
    Tj, Tinvj, absT, absTinv = (jnp.asarray(m) for m in (T, Tinv, np.abs(T), np.abs(Tinv)))
    halfj = jnp.asarray(half)
    rho = jnp.abs(sys.a) @ halfj  # (n, 4)
    if rnd is not None:
        rho = up(rho, 4) + TINY
        aM, dM = jnp.abs(sys.mats), jnp.asarray(rnd.dmats)

    def corrected(B, absP, k: int):
        """Block norms ``B`` of the float ``S M T`` (or of a nonnegative ``|S| Q |T|``) raised to
        bounds of those of the exact ``S M S^-1``; ``absP >= |S| |M| |T|``, ``k`` its products' gamma."""
        blocksum = jnp.sum(_blocks_of(absP, idx), axis=(-2, -1))
        fro = up(jnp.sqrt(jnp.sum(absP**2)), 90) + TINY_NORM
        return up(up(B, 16) + gamma(k) * up(blocksum, 24) + fro * w_T, 4) + TINY

    def blocknorm(M):  # block 2-norms of T^-1 M T
        B = _norm2x2(_blocks_of(Tinvj @ M @ Tj, idx))
        if rnd is None:
            return B
        return corrected(B, up(absTinv @ jnp.abs(M) @ absT, 18), 18)

    def colnorm(M):  # block 2-norms of the columns of T^-1 M
        c = _col_norms(Tinvj @ M, idx)
        if rnd is None:
            return c
        err = jnp.sum(jnp.pad(up(absTinv @ jnp.abs(M), 9), ((0, 1), (0, 0)))[idx], axis=1)  # (nb, k)
        return up(up(c, 4) + gamma(9) * up(err, 2), 2) + TINY_NORM

    def step(carry, xs):
        Psi, J, eps = carry
        a_n, rho_n, v_n, defect_n, ex, ra_n, rv_n = xs
        r_c = a_n @ centre  # (4,) the centre's stage values
        A_st = stage_matrices(r_c, v_n, sys.mats)  # the computed stage matrices A~
        MV = sys.mats[1] + v_n[:, None, None] * sys.mats[3]  # dA / dr at each stage
        tang = a_n.T[:, :, None, None] * MV[None]  # (2, 4, m, m): the stage matrices' derivatives in y

        def step_of(A):
            return step_matrix(A, sys.h)

        P, dP0 = jax.jvp(step_of, (A_st,), (tang[0],))
        dP = jnp.stack([dP0, jax.jvp(step_of, (A_st,), (tang[1],))[1]])
        Ac = jnp.abs(A_st)
        if rnd is None:
            Q = _second_order_at(Ac, jnp.abs(MV) * rho_n[:, None, None], sys.h)
        else:
            absv, absr = jnp.abs(v_n), jnp.abs(r_c)
            MVabs = aM[1] + absv[:, None, None] * aM[3]
            B = up(up(jnp.abs(MV) + gamma(2) * MVabs, 3) * rho_n[:, None, None], 1) + TINY
            rr = up(ra_n @ (jnp.abs(centre) + halfj) + gamma(2) * (jnp.abs(a_n) @ jnp.abs(centre)), 8) + TINY
            R_ = up(absr + rho_n + rr, 3)[:, None, None]
            V_ = up(absv + rv_n, 2)[:, None, None]
            stage_err = gamma(6) * up(
                aM[0] + absr[:, None, None] * aM[1] + absv[:, None, None] * aM[2]
                + (absr * absv)[:, None, None] * aM[3], 8
            )  # fmt: skip
            Dd = (
                dM[0] + R_ * dM[1] + V_ * dM[2] + R_ * V_ * dM[3]
                + rr[:, None, None] * (aM[1] + V_ * aM[3]) + rv_n[:, None, None] * (aM[2] + R_ * aM[3])
            )  # fmt: skip
            Dd = up(up(Dd, 12) + stage_err, 2) + TINY
            X = up(Ac + B + Dd, 3)
            prim, tan = jax.jvp(
                step_of, (X,), (up(Dd + gamma(132) * up(rho_n[:, None, None] * MVabs, 2), 2),)
            )
            products = up(jnp.abs(P) + halfj[0] * jnp.abs(dP[0]) + halfj[1] * jnp.abs(dP[1]), 4)
            Q = (
                up(_second_order_at(Ac, B, sys.h), 256) + up(tan, 160) + gamma(64) * up(prim, 64)
                + gamma(10) * products
            )  # fmt: skip
            Q = up(Q, 4) + TINY
        if defect_n is not None:
            Q = Q + defect_n
        N = blocknorm(P)
        N1 = halfj[0] * blocknorm(dP[0]) + halfj[1] * blocknorm(dP[1])
        if rnd is None:
            N2 = _norm2x2(_blocks_of(absTinv @ Q @ absT, idx))
        else:
            N1 = up(N1, 3)
            SQT = up(absTinv @ Q @ absT, 20)
            N2 = corrected(_norm2x2(_blocks_of(SQT, idx)), SQT, 0)
        psi_hat = colnorm(Psi)
        psi_J = halfj[0] * colnorm(J[0]) + halfj[1] * colnorm(J[1])
        eps = (N + N1 + N2) @ eps + N1 @ psi_J + N2 @ (psi_hat + psi_J)
        if rnd is not None:
            eps = up(eps, 32) + TINY
        J = jnp.einsum("ab,ibk->iak", P, J) + jnp.einsum("iab,bk->iak", dP, Psi)
        Psi = P @ Psi
        return (Psi, J, eps), (emit(Psi, J, eps) if ex is None else emit(Psi, J, eps, ex))

    if emit_xs is None:
        first, rest_xs = emit(Psi0, J0, eps0), None
    else:
        first = emit(Psi0, J0, eps0, jax.tree.map(lambda x: x[0], emit_xs))
        rest_xs = jax.tree.map(lambda x: x[1:], emit_xs)
    ra, rv = (None, None) if rnd is None else (jnp.asarray(rnd.a_rad), jnp.asarray(rnd.v_rad))
    xs = (sys.a, rho, sys.v, sys.defect, rest_xs, ra, rv)
    last, rest = jax.lax.scan(step, (Psi0, J0, eps0), xs)
    stacked = jax.tree.map(lambda f, r: jnp.concatenate([f[None], r]), first, rest)
    return (stacked, last) if final else stacked


def limit(cfg: CertifyConfig, mats: np.ndarray | None = None) -> dict:
    """The loop's RK4 step once the heading has converged (``r_e = 0``) and ``v_d`` has reached
    ``v* = -m11 u_d r_d / d22``: ``P_inf``, split into the position loop ``x`` (X's first four
    coordinates) and the neutral part ``n`` (the carriers, the current in the body frame, 1), which
    drives it and is not driven back (``P_inf[n, x] = 0``). The steady state ``x = Z n`` solves
    ``P_xx Z + P_xn = Z P_nn`` (a Sylvester equation: ``P_xx``'s spectrum is inside the unit
    circle, ``P_nn``'s on it), and the position error on it is ``G n``, ``G = C_x Z + C_n``."""
    mats = system_matrices(cfg) if mats is None else np.asarray(mats)
    h = cfg.steps[1]
    veh = cfg.vehicle
    v_star = -float(veh.m11) * cfg.u_d * cfg.r_d / float(veh.d22)
    A = mats[0] + v_star * mats[2]
    _, P = _rk4_stage_maps(A, h)
    pp, pn, n_p, nn = P[:4, :4], P[:4, 4:], P[4:, :4], P[4:, 4:]
    if np.abs(n_p).max() != 0.0:
        raise RuntimeError("the loop's neutral part is driven by the position loop: cannot certify for ever")
    K = np.kron(np.eye(5), pp) - np.kron(nn.T, np.eye(4))
    Z = np.linalg.solve(K, -pn.reshape(-1, order="F")).reshape(4, 5, order="F")
    C = position_map(cfg)
    return {"A": A, "P": P, "Z": Z, "G": C[:, :4] @ Z + C[:, 4:], "v_star": v_star}


def position_map_exact(cfg: CertifyConfig) -> np.ndarray:
    """:func:`position_map` in exact rationals (its ``1 / r_d`` exact)."""
    C = np.full((2, 9), Fraction(0), dtype=object)
    C[0, 0], C[0, 1], C[0, 7] = Fraction(float(cfg.gains.k1)), Fraction(1), 1 / Fraction(cfg.r_d)
    C[1, 0] = Fraction(1)
    return C


def _exact_rk4_step(A, h: Fraction) -> np.ndarray:
    """RK4's step of ``y' = A y`` in exact arithmetic (``A`` Fractions): on a linear system it is
    the Taylor polynomial ``I + hA + (hA)^2/2 + (hA)^3/6 + (hA)^4/24``."""
    B = A * h
    P = np.array([[Fraction(int(i == j)) for j in range(len(A))] for i in range(len(A))], dtype=object)
    term = P
    for k in range(1, 5):
        term = term @ B / k
        P = P + term
    return P


def _step_after(P, dP, Z_rows, Z, C, A):
    """What :func:`forever` needs of one step after ``t_final`` (``P``, enclosed within ``dP``;
    ``Z`` any approximate steady state, ``Z_rows`` the one :func:`_tube_in` measured with):
    ``kappa, sigma`` bound ``sup_k, sum_k ||P_xx^k||``; ``rho >= ||P_xx Z + P_xn - Z P_nn||`` (the
    steady state's residual, in exact arithmetic on the floats plus the radii); ``dZ >= ||Z -
    Z_rows||_F``; ``G = C_x Z + C_n`` exact, rounded, with its radius; the norms."""
    pp, pn, nn = P[:4, :4], P[:4, 4:], P[4:, 4:]
    dpp, dpn, dnn = dP[:4, :4], dP[:4, 4:], dP[4:, 4:]
    X, Zx = verified.exact, verified.exact(Z)
    res = np.abs(X(pp) @ Zx + X(pn) - Zx @ X(nn))
    res = np.array([_up_float(q) for q in res.ravel()]).reshape(res.shape)
    res = up(res + dpp @ np.abs(Z) + dpn + np.abs(Z) @ dnn, 12)
    kappa, sigma = verified.power_bounds(pp, dpp)
    G, dG = verified.rounded(C[:, :4] @ Zx + C[:, 4:])
    Cf, dC = verified.rounded(C)
    return {
        "kappa": kappa,
        "sigma": sigma,
        "rho": verified.frob_up(res),
        "dZ": verified.frob_up(_radius_of(Z, verified.exact(Z_rows))),
        "Z": Z,
        "G": G,
        "dG": dG,
        "nZ": verified.norm2_up(Z),
        "nIZ": verified.norm2_up(np.hstack([np.eye(4), -Z])),
        "nG": verified.norm2_up(G, dG),
        "nCx": verified.norm2_up(Cf[:, :4], dC[:, :4]),
        "nC": verified.norm2_up(Cf, dC),
    }


def after_inputs(cfg: CertifyConfig, lim: dict) -> dict:
    """The parts of :func:`forever` that depend on ``cfg`` alone, rigorously: the exact model's
    limit ``A_inf = A00 + v* Av`` (Fractions, :func:`exact_system_matrices`); its RK4 step exactly
    and the ODE's ``expm(h A_inf)`` enclosed (:func:`auvjax.studies.verified.expm_enclosure`); for
    each, :func:`_step_after`; the heading's and ``v_d``'s decay (RK4's maps exactly, the exact
    flows enclosed) and their values at ``t_final`` (:func:`upstream_enclosure`,
    :func:`_exact_flows`); the norms, all by :func:`auvjax.studies.verified.norm2_up`. A step
    whose neutral part is not shown non-expansive (RK4's: ``I - P_nn^T P_nn`` positive
    semidefinite, exactly; the ODE's: ``A_nn`` exactly skew, so ``expm(h A_nn)`` is orthogonal)
    is marked ``None`` (no bound for ever)."""
    n, h = cfg.steps
    hx = Fraction(h)
    veh = cfg.vehicle
    F = lambda x: Fraction(float(x))  # noqa: E731
    ex = exact_system_matrices(cfg)
    v_star = -F(veh.m11) * F(cfg.u_d) * F(cfg.r_d) / F(veh.d22)
    A = ex[0] + v_star * ex[2]
    if any(q != 0 for q in A[4:, :4].ravel()):
        raise RuntimeError("the loop's neutral part is driven by the position loop: cannot certify for ever")
    C = position_map_exact(cfg)
    Af, dA = verified.rounded(A)
    P_rk4 = _exact_rk4_step(A, hx)
    steps = {"rk4": verified.rounded(P_rk4), "ode": verified.expm_enclosure(*verified.rounded(A * hx))}
    eye5 = np.array([[Fraction(int(i == j)) for j in range(5)] for i in range(5)], dtype=object)
    neutral_ok = {
        "rk4": verified.psd_exact(eye5 - P_rk4[4:, 4:].T @ P_rk4[4:, 4:]),
        "ode": all(q == 0 for q in (A[4:, 4:] + A[4:, 4:].T).ravel()),
    }
    out = {}
    for name, (P, dP) in steps.items():
        pp, pn, nn = P[:4, :4], P[:4, 4:], P[4:, 4:]
        if name == "rk4":
            Z = lim["Z"]
        else:  # the ODE's own steady state (any Z is sound: its residual is carried)
            K = np.kron(np.eye(5), pp) - np.kron(nn.T, np.eye(4))
            Z = np.linalg.solve(K, -pn.reshape(-1, order="F")).reshape(4, 5, order="F")
        part = _step_after(P, dP, lim["Z"], Z, C, A) if neutral_ok[name] else None
        if part is not None:
            GA = (C[:, :4] @ verified.exact(Z) + C[:, 4:]) @ A[4:, 4:]
            GAf, dGA = verified.rounded(GA)
            CA, dCA = verified.rounded(C[:, :4] @ A[:4, :4])
            part.update(
                nGA_c=verified.norm2_up(GAf[:, 0:2], dGA[:, 0:2]),
                nGA_cur=verified.norm2_up(GAf[:, 2:4], dGA[:, 2:4]),
                nGA_one=verified.norm2_up(GAf[:, 4:5], dGA[:, 4:5]),
                nCA=verified.norm2_up(CA, dCA),
            )
        out[name] = part
    # the heading (psi_e, r_e) and v_d - v*
    k4 = F(cfg.gains.k4)
    Hx = [[Fraction(0), Fraction(1)], [Fraction(-1), -k4]]
    Hf, dH = verified.rounded(np.array(Hx, dtype=object))
    nH = verified.norm2_up(Hf, dH)
    Sx, Px = _exact_rk4_maps(Hx, hx)
    P_n = np.linalg.matrix_power(np.array(Px, dtype=object), n)  # exact (dyadic: h, k4 are floats)
    lam = F(veh.d22) / F(veh.m22)
    Sv, Pv = _exact_rk4_maps([[-lam, Fraction(0)], [Fraction(0), Fraction(0)]], hx)
    flows = _exact_flows(cfg, steps=[n])
    E_ode = verified.expm_enclosure(*verified.rounded(np.array(Hx, dtype=object) * hx))
    out["heading"] = {
        "rk4": {
            "power": verified.power_bounds(*verified.rounded(np.array(Px, dtype=object))),
            "stage_r": max(verified.norm2_up(*verified.rounded(np.array(S[1], dtype=object))) for S in Sx),
            "at_end": verified.norm2_up(*verified.rounded(P_n)),
            "q_v": abs(Pv[0][0]),
            "stage_v": max(abs(S[0][0]) for S in Sv),
        },
        "ode": {
            "power": verified.power_bounds(*E_ode),
            "stage_r": Fraction(verified.exp_up(Fraction(nH) * hx)),
            "at_end": verified.norm2_up(flows["E"][0], flows["E_rad"][0]),
            "q_v": Fraction(verified.exp_up(-lam * hx)),
            "stage_v": Fraction(1),
        },
    }
    mats = [verified.rounded(ex[i]) for i in range(4)]
    out.update(
        v_star=v_star,
        nA=verified.norm2_up(Af, dA),
        nAxx=verified.norm2_up(Af[:4, :4], dA[:4, :4]),
        nH=nH,
        nAr=verified.norm2_up(*mats[1]),
        nAv=verified.norm2_up(*mats[2]),
        nArv=verified.norm2_up(*mats[3]),
    )
    return out


def _inflate(D: int, rigorous: bool = True) -> float:
    """``1 / cos(pi / D)``: ``|p| <= max_i d_i . p`` times it over ``D`` directions ``d_i``; with
    ``rigorous`` for the computed directions and the gap between them (:func:`position_blocks`)."""
    if rigorous:
        return up(1.0 / (math.cos(math.pi / D) - 1e-13 - 2.0**-48), 2)
    return 1.0 / math.cos(math.pi / D)


def _directions(D: int) -> np.ndarray:
    """The support function's ``D`` directions ``(cos, sin)`` of ``fl(2 pi i / D)``, by glibc."""
    ang = 2 * np.pi * np.arange(D) / D
    return np.array([[math.cos(t), math.sin(t)] for t in ang])


def _steady_sup(G, dG, c1: Fraction, speeds, D: int) -> list[Fraction]:
    """Per speed ``V``: an upper bound of ``sup |G n|`` over ``n = (c, current, 1)``, ``|c| <=
    c1``, ``|current| <= V`` in any direction: ``max_i`` of the support ``d_i . G_one + c1 |d_i
    G_c| + V |d_i G_cur|`` (the float products within ``gamma_2 |d| |G|`` plus ``|d| dG``, the
    sums within ``gamma_3`` of their absolute values), times :func:`_inflate`."""
    d = _directions(D)
    g = d @ G  # (D, 5)
    eg = up(np.abs(d) @ (gamma(2) * np.abs(G) + dG), 4)
    one = g[:, 4]
    cur_n = up(np.hypot(np.abs(g[:, 2]) + eg[:, 2], np.abs(g[:, 3]) + eg[:, 3]), 4)
    c_n = up(np.hypot(np.abs(g[:, 0]) + eg[:, 0], np.abs(g[:, 1]) + eg[:, 1]), 4)
    c1f = _up_float(c1)
    out = []
    for V in np.asarray(speeds, float):
        t2, t3 = up(c1f * c_n, 1), up(V * cur_n, 1)
        s = one + t2 + t3
        s = s + up(eg[:, 4] + gamma(3) * (np.abs(one) + t2 + t3), 4)
        out.append(Fraction(float(up(max(float(np.max(s)), 0.0) * _inflate(D), 1))))
    return out


def forever(cfg: CertifyConfig, pre: dict, speeds, transient, neutral, ode: bool = False) -> np.ndarray:
    """A bound on ``|(x_e, y_e)|`` at every step from ``t_final`` on, for ever, of the RK4 model,
    per largest current speed (inf where it cannot be shown); ``pre`` from :func:`after_inputs`.
    Every quantity is an upper bound of the exact model's (rationals for the combination,
    :mod:`auvjax.studies.verified` for the norms, powers and exponentials), so this holds with
    rounding enclosed.

    After ``t_final`` the step is ``P_inf + dP_j``, ``dP_j`` from what is left of the heading error
    and of ``v_d - v*`` (both decay geometrically, exactly as RK4 computes them; ``||dP_j|| <=
    f(a + d_j) - f(a)``, ``f(x) = sum_{k=1..4} (h x)^k / k!``, ``a = ||A_inf||``, ``d_j`` the stage
    matrices' largest deviation). Write ``x = Z n + delta`` for a computed ``Z`` (the Sylvester
    equation ``P_xx Z + P_xn = Z P_nn``'s solution up to a residual ``R``, ``||R|| <= rho``):
    ``delta_{j+1} = P_xx delta_j + R n_j + [I, -Z] dP_j X_j`` and ``n_{j+1} = P_nn n_j + [0, I]
    dP_j X_j`` with ``P_nn`` non-expansive. With ``S = sum_j ||dP_j||``, ``kappa = sup_k
    ||P_xx^k||``, ``sigma = sum_k ||P_xx^k||``, and ``delta_N``, ``n_N`` bounded over the box at
    ``t_final`` (``transient``, ``neutral``: per speed, over the cells), ``sup_j |X_j| <= Xbar =
    (kappa |delta_N| + (1 + ||Z|| + sigma rho) |n_N|) / (1 - S (kappa ||[I, -Z]|| + 1 + ||Z|| +
    sigma rho))`` and

        |p_j| <= sup |G n| + ||G|| Xbar S + ||C_x|| delta_bar,
        delta_bar = kappa (|delta_N| + ||[I, -Z]|| Xbar S) + sigma rho (|n_N| + S Xbar),

    the first term over every rotation of the current (``|current| <= V``), the carriers within
    what is left of the heading error, the constant: the exact steady state's largest error (the
    analytic bound of the RK4 model, whatever the current's direction).

    ``ode``: the same for the ODE at every time from ``t_final`` on: the exact flow's step
    ``expm(h A_inf)`` for ``P_inf`` (its steady state ``Z``; ``transient`` measured with RK4's
    ``Z`` gains ``||Z_ode - Z|| neutral``), ``f(x) = exp(h x) - 1``, the heading's ``expm(H h)``,
    ``v_d``'s ``exp(-lam h)``, the stage values replaced by the step's largest values; and between
    the steps ``(h/2)`` times a bound on ``|p'| = |G A_nn n + C_x A_xx delta + C dA X|`` (the
    current's ``|V|`` and the carriers' ``|psi_e|`` for ``n``; ``delta`` and ``X`` grown within
    the step by ``exp(||A|| h)``).
    """
    n, h = cfg.steps
    Q = lambda x: x if isinstance(x, Fraction) else Fraction(float(x))  # noqa: E731 (floats exactly)
    speeds = np.asarray(speeds, float)
    part, hd = pre["ode" if ode else "rk4"], pre["heading"]["ode" if ode else "rk4"]
    if part is None:
        return np.full(len(speeds), math.inf)
    kappa, sigma = part["kappa"], part["sigma"]
    kappa_h, sum_h = hd["power"]
    q_v = hd["q_v"]
    if not (kappa < math.inf and sum_h < math.inf and q_v < 1):
        return np.full(len(speeds), math.inf)
    kappa, sigma, kappa_h, sum_h = Q(kappa), Q(sigma), Q(kappa_h), Q(sum_h)
    hx, rho, nZ, nIZ = Fraction(h), Q(part["rho"]), Q(part["nZ"]), Q(part["nIZ"])
    z_N = Q(hd["at_end"]) * Fraction(verified.sqrt_up(Q(cfg.psi_box) ** 2 + Q(cfg.vel_box) ** 2))
    v_abs = abs(pre["v_star"])
    dev_v_N = v_abs * Fraction(verified.power_up(q_v, n))  # |v_d - v*| at t_final (v_d(0) = 0)
    stage_r, stage_v = hd["stage_r"], hd["stage_v"]
    stage_r = Q(stage_r)
    nAr, nAv, nArv, a = (Q(pre[k]) for k in ("nAr", "nAv", "nArv", "nA"))
    v_big = v_abs + stage_v * dev_v_N
    d_N = stage_r * z_N * (nAr + v_big * nArv) + stage_v * dev_v_N * nAv  # the largest deviation
    sum_d = stage_r * z_N * sum_h * (nAr + v_big * nArv) + stage_v * nAv * dev_v_N / (1 - q_v)
    if ode:
        f_prime = hx * Q(verified.exp_up(hx * (a + d_N)))
    else:
        f_prime = sum(hx**k * (a + d_N) ** (k - 1) / math.factorial(k - 1) for k in range(1, 5))
    S = f_prime * sum_d  # >= sum_j f(a + d_j) - f(a) (f convex, d_j <= d_N)
    c = kappa * nIZ + 1 + nZ + sigma * rho
    if not S * c < 1:
        return np.full(len(speeds), math.inf)
    psi_N = z_N
    c1 = Fraction(verified.sqrt_up(psi_N**4 / 4 + psi_N**2))  # |(cos psi_e - 1, sin psi_e)| at t_final
    steady = _steady_sup(part["G"], part["dG"], c1, speeds, cfg.directions)
    nG, nCx = Q(part["nG"]), Q(part["nCx"])
    out = []
    for i, V in enumerate(speeds):
        dN = Q(transient[i]) + Q(part["dZ"]) * Q(neutral[i])  # |[I, -Z] X| at t_final for this Z
        nN = Q(neutral[i])
        Xbar = (kappa * dN + (1 + nZ + sigma * rho) * nN) / (1 - S * c)
        delta_bar = kappa * (dN + nIZ * Xbar * S) + sigma * rho * (nN + S * Xbar)
        bound = steady[i] + nG * Xbar * S + nCx * delta_bar
        if ode:  # between the steps: (h/2) |p'|
            psi_sup = z_N * kappa_h * Q(verified.exp_up(Q(pre["nH"]) * hx))  # |psi_e(t)|, t >= t_final
            X_cont = Xbar * Q(verified.exp_up((a + d_N) * hx))
            delta_cont = Q(verified.exp_up(Q(pre["nAxx"]) * hx)) * (delta_bar + hx * nIZ * d_N * X_cont)
            rate = (
                Q(part["nGA_c"]) * psi_sup
                + Q(V) * Q(part["nGA_cur"])
                + Q(part["nGA_one"])
                + Q(part["nCA"]) * delta_cont
                + Q(part["nC"]) * d_N * X_cont
            )
            bound = bound + hx / 2 * rate
        out.append(_up_float(bound))
    return np.array(out)


# -- the ODE: RK4's truncation error and the times between steps --------------------------------

#: Taylor order of the exact flow's majorant series (the rest by a Cauchy estimate).
ODE_ORDER = 24


def _heading_matrix(cfg: CertifyConfig) -> np.ndarray:
    return np.array([[0.0, 1.0], [-1.0, -float(cfg.gains.k4)]])


def heading_flow(H: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``expm(H t)`` for a real 2x2 ``H`` at every time of ``t`` (shape ``(len(t), 2, 2)``), in
    closed form: with ``mu = tr(H) / 2`` and ``delta^2 = mu^2 - det(H)``, ``expm(H t) = e^(mu t)
    (c(t) I + s(t) (H - mu I))``, ``(c, s) = (cosh(delta t), sinh(delta t) / delta)`` (``delta^2
    > 0``), ``(cos(w t), sin(w t) / w)`` with ``w^2 = -delta^2`` (``< 0``), ``(1, t)`` (``= 0``)."""
    t = np.asarray(t, float)
    mu = 0.5 * (H[0, 0] + H[1, 1])
    d2 = mu * mu - (H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0])
    if d2 > 0:
        d = math.sqrt(d2)
        c, s = np.cosh(d * t), np.sinh(d * t) / d
    elif d2 < 0:
        w = math.sqrt(-d2)
        c, s = np.cos(w * t), np.sin(w * t) / w
    else:
        c, s = np.ones_like(t), t
    N = H - mu * np.eye(2)
    return np.exp(mu * t)[:, None, None] * (c[:, None, None] * np.eye(2) + s[:, None, None] * N)


def _exp_tail(x, m: int):
    """``sum_{j > m} x^j / j!`` bounded by ``x^(m+1) / (m+1)! e^x`` (x >= 0)."""
    return x ** (m + 1) / math.factorial(m + 1) * np.exp(x)


def _np_step_and_tangent(A, dA, h):
    """RK4's step matrix of the stage matrices ``A`` (..., 4, m, m) and its derivative along ``dA``."""
    eye = np.eye(A.shape[-1])
    K1, d1 = A[..., 0, :, :], dA[..., 0, :, :]
    B = eye + h / 2 * K1
    K2, d2 = A[..., 1, :, :] @ B, dA[..., 1, :, :] @ B + h / 2 * A[..., 1, :, :] @ d1
    B = eye + h / 2 * K2
    K3, d3 = A[..., 2, :, :] @ B, dA[..., 2, :, :] @ B + h / 2 * A[..., 2, :, :] @ d2
    B = eye + h * K3
    K4, d4 = A[..., 3, :, :] @ B, dA[..., 3, :, :] @ B + h * A[..., 3, :, :] @ d3
    return eye + h / 6 * (K1 + 2 * K2 + 2 * K3 + K4), h / 6 * (d1 + 2 * d2 + 2 * d3 + d4)


def _poly_mul(a, b):
    """Product of matrix polynomials ``(n, da, m, m) x (n, db, m, m)`` (coefficients, lowest first)."""
    out = np.zeros((a.shape[0], a.shape[1] + b.shape[1] - 1, *a.shape[2:]))
    for i in range(a.shape[1]):
        out[:, i : i + b.shape[1]] += a[:, i : i + 1] @ b
    return out


def _exact_flows(cfg: CertifyConfig, steps=None) -> dict:
    """``expm(H t_n)`` and ``c(t_n) = v* e^(-lam t_n)`` at ``t_n = n h`` (exact reals) in 40-digit
    mpmath (the closed form of :func:`heading_flow`), as floats with radii that contain the
    exact values: the float's distance from the 40-digit value, raised, plus ``1e-30`` relative
    for mpmath's own error. Also ``v_d(t_n) = v* - c(t_n)`` likewise."""
    import mpmath

    n, h = cfg.steps
    veh = cfg.vehicle
    mp = mpmath.mp
    with mp.workdps(40):
        k4, hh = mp.mpf(float(cfg.gains.k4)), mp.mpf(h)
        m11, m22, d22 = (mp.mpf(float(x)) for x in (veh.m11, veh.m22, veh.d22))
        v_star = -m11 * mp.mpf(cfg.u_d) * mp.mpf(cfg.r_d) / d22
        lam = d22 / m22
        mu = -k4 / 2
        d2 = mu * mu - 1  # det(H) = 1
        E, Er, cv, cr, vv, vr = [], [], [], [], [], []

        def fr(x):  # (float, a radius containing x)
            f = float(x)
            return f, float(abs(x - f)) * (1 + 2.0**-50) + float(abs(x)) * 1e-30 + 1e-300

        at = range(n + 1) if steps is None else steps
        for i in at:
            t = i * hh
            if d2 > 0:
                d = mp.sqrt(d2)
                cc, ss = mp.cosh(d * t), mp.sinh(d * t) / d
            elif d2 < 0:
                w = mp.sqrt(-d2)
                cc, ss = mp.cos(w * t), mp.sin(w * t) / w
            else:
                cc, ss = mp.mpf(1), t
            e = mp.exp(mu * t)
            ent = [e * (cc - ss * mu), e * ss, -e * ss, e * (cc + ss * (-k4 - mu))]
            pairs = [fr(x) for x in ent]
            E.append([p[0] for p in pairs])
            Er.append([p[1] for p in pairs])
            ci = v_star * mp.exp(-lam * t)
            (cf, cfr), (vf, vfr) = fr(ci), fr(v_star - ci)
            cv.append(cf)
            cr.append(cfr)
            vv.append(vf)
            vr.append(vfr)
    shape = (len(at), 2, 2)
    return {
        "E": np.array(E).reshape(shape),
        "E_rad": np.array(Er).reshape(shape),
        "c": np.array(cv),
        "c_rad": np.array(cr),
        "v_d": np.array(vv),
        "v_d_rad": np.array(vr),
    }


def ode_defect(cfg: CertifyConfig, mats: np.ndarray | None = None, rigorous: bool = False) -> dict:
    """Entrywise bounds, uniform over the heading box, of what separates the ODE from the engine's
    RK4 steps, per step ``n`` (arrays ``(n, 9, 9)``).

    ``delta``: ``|Phi_n - P_n|``, ``Phi_n`` the exact flow of ``X' = A(r_e(t), v_d(t)) X`` over
    ``[t_n, t_n + h]`` from the exact heading ``expm(H t_n) y`` and ``v_d(t_n) = v* (1 - e^(-lam
    t_n))``, ``P_n`` the engine's RK4 step (stage values from RK4's heading and ``v_d``). It is
    ``A_n + B_n``: ``B_n`` the step matrix at the exact against RK4's stage values (the majorant
    ``F(s)`` of :func:`second_order` with the stage values' deviation, bounded by ``F'(1) >= F(1)
    - F(0)``); ``A_n`` RK4's local error from the exact state, ``sum_{k >= 5} h^k (Phi^_k +
    P^_k)``: ``Phi`` and RK4's ``P(s)`` (a polynomial in the step ``s``) agree to order 4, ``Phi^_k``
    the majorant of the flow's Taylor coefficients (``(k+1) Phi^_{k+1} = sum_j A^_j Phi^_{k-j}``,
    ``A^_j`` entrywise bounds of ``A(t_n + tau)``'s, up to :data:`ODE_ORDER`; the rest by the
    scalar majorant ``exp(g)`` and a Cauchy estimate), ``P^_k`` exact polynomial arithmetic on
    the stage matrices' majorant coefficients.

    ``flow``: ``|Phi(tau) - I|`` for ``tau`` in ``[0, h]``; ``rate``: ``|A(t_n + tau) Phi(tau) -
    A(t_n)|`` there (the variation of ``p'`` within the step). ``r_row`` (``(n + 1, 2)``):
    ``r_e(t_n) = r_row[n] . y`` exactly; ``v_d`` (``(n + 1,)``) exactly.

    ``rigorous``: ``delta``, ``flow`` and ``rate`` are upper bounds in exact arithmetic despite
    rounding: the exact flows from 40-digit mpmath with radii (:func:`_exact_flows`), ``H^j`` in
    exact rationals, the exact system matrices' distance (:func:`matrix_rounding`) and RK4's
    heading and ``v_d`` enclosures (:func:`upstream_enclosure`) in every absolute value, glibc's
    ``exp``/``expm1`` (``math``) in the Cauchy estimate; every majorant, a program of ``+ * /``
    on nonnegative numbers, raised by :func:`up` for its depth; ``r_row`` and ``v_d`` are then the
    40-digit values' floats, with their radii ``r_row_rad`` and ``v_d_rad``."""
    mats = system_matrices(cfg) if mats is None else np.asarray(mats)
    n, h = cfg.steps
    K = ODE_ORDER
    veh = cfg.vehicle
    H = _heading_matrix(cfg)
    ymax = np.array([cfg.psi_box, cfg.vel_box])
    lam = float(veh.d22) / float(veh.m22)
    v_star = -float(veh.m11) * cfg.u_d * cfg.r_d / float(veh.d22)
    t = np.arange(n + 1) * h
    E = heading_flow(H, t)  # (n + 1, 2, 2): expm(H t_n) in closed form (no powers accumulated)
    c_all = v_star * np.exp(-lam * t)  # v_d(t) = v* - c(t)
    r_row, v_ex = E[:, 1, :], v_star - c_all
    E, c = E[:-1], c_all[:-1]
    v0 = v_star - c
    Hn = np.abs(H).sum(axis=1).max()  # ||H||_inf
    aA = np.abs(mats)
    absE, absc, absv0 = np.abs(E), np.abs(c), np.abs(v0)
    if rigorous:
        ex = _exact_flows(cfg)
        E, c = ex["E"][:-1], ex["c"][:-1]
        absE, absc = np.abs(E) + ex["E_rad"][:-1], np.abs(c) + ex["c_rad"][:-1]
        absv0 = np.abs(ex["v_d"][:-1]) + ex["v_d_rad"][:-1]
        dM = matrix_rounding(cfg, mats)
        aA = aA + dM
        lam = _up_float(Fraction(float(veh.d22)) / Fraction(float(veh.m22)))
        Hn = up(Hn, 1)
    m_n = (absE @ ymax).max(axis=1)  # >= |h(t_n)|_inf over the box
    # Taylor coefficients of r_e(t_n + tau) (rho_j) and v_d(t_n + tau) (nu_j), bounded over the box
    Hp = [np.linalg.matrix_power(H, j) for j in range(K + 1)]
    if not rigorous:
        rho = np.stack([np.abs((Hp[j] @ E)[:, 1, :]) @ ymax / math.factorial(j) for j in range(K + 1)], 1)
    else:  # H^j exactly, |H^j E_exact| <= |fl(H^j E)| + gamma_2 |H^j| |E| + |H^j| E_rad + dH^j |E_exact|
        Hx = [[Fraction(0), Fraction(1)], [Fraction(-1), -Fraction(float(cfg.gains.k4))]]
        P_ = [[Fraction(1), Fraction(0)], [Fraction(0), Fraction(1)]]
        rho = []
        for j in range(K + 1):
            Hj = np.array([[float(q) for q in row] for row in P_])
            dHj = _radius_of(Hj, P_)
            bound = np.abs(Hj @ E) + (gamma(2) * np.abs(Hj) + dHj) @ absE + np.abs(Hj) @ ex["E_rad"][:-1]
            rho.append(up(up(bound, 4)[:, 1, :] @ ymax / math.factorial(j), 6))
            P_ = [[Hx[i][0] * P_[0][k] + Hx[i][1] * P_[1][k] for k in range(2)] for i in range(2)]
        rho = np.stack(rho, 1)
    nu = np.stack([absv0] + [absc * lam**j / math.factorial(j) for j in range(1, K + 1)], 1)
    rn = np.stack([sum(rho[:, i] * nu[:, j - i] for i in range(j + 1)) for j in range(K + 1)], 1)
    Ahat = (
        rho[:, :, None, None] * aA[1] + nu[:, :, None, None] * aA[2] + rn[:, :, None, None] * aA[3]
    )  # (n, K + 1, 9, 9)
    Ahat[:, 0] += aA[0]
    # the flow's majorant coefficients, scaled: F_k = h^k Phi^_k
    Ah = Ahat * (h ** np.arange(K + 1))[None, :, None, None]
    F = [np.broadcast_to(np.eye(9), (n, 9, 9))]
    for k in range(K):
        F.append(h / (k + 1) * sum(Ah[:, j] @ F[k - j] for j in range(k + 1)))
    F = np.stack(F, 1)  # (n, K + 1, 9, 9)
    # the rest, k > K: the scalar majorant exp(g(tau)), g' >= sum_j ||A_j||_inf tau^j, by Cauchy at R
    nA = [m.sum(axis=1).max() for m in aA]
    lam_ = max(lam, 1e-300)
    expm1 = np.vectorize(math.expm1) if rigorous else np.expm1  # (glibc's where rigorous)
    exp = np.vectorize(lambda x: math.exp(x) if x < 709 else math.inf, otypes=[float]) if rigorous else np.exp

    def g(R):
        if rigorous:  # expm1(a R) / a grows with a (raised) and with its argument (raised); eHv >= eHv - eH
            e_of = lambda a: up(up(float(expm1(up(a * R, 1))), 4) / a, 2)  # noqa: E731
            eH, ev, eHv = e_of(Hn), e_of(lam_), e_of(up(Hn + lam_, 1))
            return up(
                nA[0] * R + nA[1] * m_n * eH + nA[2] * (absv0 * R + absc * ev)
                + nA[3] * m_n * (absv0 * eH + absc * eHv), 16
            )  # fmt: skip
        eH = (expm1(Hn * R) / Hn) if Hn > 0 else R
        ev = expm1(lam_ * R) / lam_
        eHv = expm1((Hn + lam_) * R) / (Hn + lam_)
        return (
            nA[0] * R
            + nA[1] * m_n * eH
            + nA[2] * (np.abs(v0) * R + np.abs(c) * ev)
            + nA[3] * m_n * (np.abs(v0) * eH + np.abs(c) * (eHv - eH))
        )

    tail = np.full(n, np.inf)
    for f in (2.0, 3.0, 5.0, 10.0, 20.0, 50.0):
        with np.errstate(over="ignore"):
            g_f = g(f * h)
            bound = (up(exp(g_f), 4) if rigorous else exp(g_f)) * (1 / f) ** (K + 1) / (1 - 1 / f)
            tail = np.minimum(tail, up(bound, 64) if rigorous else bound)
    tail = tail[:, None, None]
    # RK4's step as a polynomial in s from the exact state: stage values' coefficients (scaled by h^i)
    cs = [[1.0], [1.0, 0.5], [1.0, 0.5, 0.25], [1.0, 1.0, 0.5, 0.25]]
    stages = []
    for ck in cs:
        rs = np.stack([ck[i] * math.factorial(i) * rho[:, i] * h**i for i in range(len(ck))], 1)
        vs = np.stack([absv0] + [absc * ck[i] * (lam * h) ** i for i in range(1, len(ck))], 1)
        rv = np.stack([sum(rs[:, i] * vs[:, j - i] for i in range(j + 1) if i < len(ck) and j - i < len(ck))
                       for j in range(2 * len(ck) - 1)], 1)  # fmt: skip
        St = np.zeros((n, 2 * len(ck) - 1, 9, 9))
        St[:, : len(ck)] += rs[:, :, None, None] * aA[1] + vs[:, :, None, None] * aA[2]
        St += rv[:, :, None, None] * aA[3]
        St[:, 0] += aA[0]
        stages.append(St)  # the coefficient of sigma^i is h^i times that of s^i

    def shift(p, c_):  # c_ s p(s) in the scaled coefficients (s = h sigma)
        return np.concatenate([np.zeros_like(p[:, :1]), c_ * h * p], 1)

    one = np.zeros((n, 1, 9, 9))
    one[:, 0] = np.eye(9)

    def plus(a, b):
        m = max(a.shape[1], b.shape[1])
        return np.pad(a, ((0, 0), (0, m - a.shape[1]), (0, 0), (0, 0))) + np.pad(
            b, ((0, 0), (0, m - b.shape[1]), (0, 0), (0, 0))
        )

    K1 = stages[0]
    K2 = _poly_mul(stages[1], plus(one, shift(K1, 0.5)))
    K3 = _poly_mul(stages[2], plus(one, shift(K2, 0.5)))
    K4 = _poly_mul(stages[3], plus(one, shift(K3, 1.0)))
    Phat = shift(plus(plus(K1, 2 * K2), plus(2 * K3, K4)), 1 / 6)  # (P~ - I)'s majorant
    local = F[:, 5:].sum(1) + tail + Phat[:, 5:].sum(1)
    if rigorous:  # (F's recursion: depth below 24 (9 + 24 + 2) + 24; Phat's below 200; both nonnegative)
        local = up(up(F[:, 5:], 1000).sum(1) + tail + up(Phat[:, 5:], 400).sum(1), 24) + TINY
    # the stage values at the exact state against RK4's: their deviation, and F'(1) >= F(1) - F(0)
    S, _ = _rk4_stage_maps(H, h)
    a, v_rk, heading = upstream(cfg)
    dr = np.abs(np.einsum("kj,njl->nkl", S[:, 1, :], E - heading[:-1])) @ ymax  # (n, 4)
    if rigorous:  # |S_ex (E_ex - heading_ex)| with S's, E's and RK4's heading's radii
        enc = upstream_enclosure(cfg)
        Sx, _ = _exact_rk4_maps(Hx, Fraction(h))
        dS = _radius_of(S, Sx)[:, 1, :]
        gap = up(np.abs(E - heading[:-1]), 1) + ex["E_rad"][:-1] + enc["heading_rad"][:-1]
        dr = up(np.einsum("kj,njl->nkl", np.abs(S[:, 1, :]) + dS, up(gap, 2)) @ ymax, 8)
    vd_a = -float(veh.m11) / float(veh.m22) * cfg.u_d * cfg.r_d
    Sv, Pv = _rk4_stage_maps(np.array([[-lam, vd_a], [0.0, 0.0]]), h)
    v_rk_n = np.empty(n + 1)
    v_rk_n[0] = 0.0
    w = np.array([0.0, 1.0])
    for i in range(n):
        w = Pv @ w
        v_rk_n[i + 1] = w[0]
    dv = np.abs(Sv[:, 0, 0])[None] * np.abs(v_ex[:-1] - v_rk_n[:-1])[:, None]  # (n, 4)
    rmax = np.abs(a) @ ymax  # (n, 4)
    v4 = v_rk[:, :, None, None]
    Br = np.abs(mats[1] + v4 * mats[3])
    Ac = np.abs(mats[0] + v4 * mats[2]) + rmax[:, :, None, None] * Br
    if rigorous:  # the same with every input's radius: v_d's exact flow and RK4's, S_v's, a's, mats'
        Pvx = _exact_rk4_maps(
            [[-Fraction(float(veh.d22)) / Fraction(float(veh.m22)), -(Fraction(float(veh.m11)) / Fraction(
                float(veh.m22))) * Fraction(cfg.u_d) * Fraction(cfg.r_d)], [Fraction(0), Fraction(0)]],
            Fraction(h),
        )  # fmt: skip
        dSv, dPv = _radius_of(Sv, Pvx[0]), _radius_of(Pv, Pvx[1])
        _, w_rad, _, _ = _enclose_linear_recursion(Sv, Pv, dSv, dPv, np.array([[0.0], [1.0]]), n)
        gap_v = up(np.abs(ex["v_d"][:-1] - v_rk_n[:-1]), 1) + ex["v_d_rad"][:-1] + w_rad[:-1, 0, 0]
        dv = up((np.abs(Sv[:, 0, 0]) + dSv[:, 0, 0])[None] * up(gap_v, 2)[:, None], 4)
        rmax = up((np.abs(a) + enc["a_rad"]) @ ymax, 4)
        vr = enc["v_rad"][:, :, None, None]
        av, am = np.abs(v4), np.abs(mats)
        Br = up(Br + gamma(2) * (am[1] + av * am[3]) + dM[1] + av * dM[3] + vr * aA[3], 4)
        Ac = (
            np.abs(mats[0] + v4 * mats[2]) + gamma(2) * (am[0] + av * am[2]) + dM[0] + av * dM[2] + vr * aA[2]
        )
        Ac = up(up(Ac, 4) + rmax[:, :, None, None] * Br, 2)
    Bm = (
        dr[:, :, None, None] * Br
        + dv[:, :, None, None] * (aA[2] + rmax[:, :, None, None] * aA[3])
        + (dr * dv)[:, :, None, None] * aA[3]
    )
    _, discrete = _np_step_and_tangent(Ac + Bm, Bm, h)
    if rigorous:  # (the tangent of RK4's step on nonnegative matrices: depth below 100)
        discrete = up(discrete, 128) + TINY
    # the flow and the rate within the step
    flow = F[:, 1:].sum(1) + tail
    dA = Ahat[:, 1:] * (h ** np.arange(1, K + 1))[None, :, None, None]
    half = K // 2
    tr = m_n * _exp_tail(Hn * h, half)
    tv = np.abs(c) * _exp_tail(lam * h, half)
    rfull, vfull = m_n * np.exp(Hn * h), np.abs(v0) + np.abs(c) * np.exp(lam * h)
    dA = dA.sum(1) + (tr * nA[1] + tv * nA[2] + (rfull * tv + tr * vfull) * nA[3])[:, None, None]
    rate = (Ahat[:, 0] + dA) @ flow + dA
    extra = {}
    if rigorous:  # the same majorants, raised, with glibc's exp and every input's radius
        flow = up(up(F[:, 1:], 1000).sum(1) + tail, 24) + TINY
        dA = up(Ahat[:, 1:] * (h ** np.arange(1, K + 1))[None, :, None, None], 2 * K + 8).sum(1)
        fact = float(math.factorial(half + 1))
        tr = up(m_n * (Hn * h) ** (half + 1) / fact * math.exp(up(Hn * h, 1)), 2 * half + 12)
        tv = up(absc * (lam * h) ** (half + 1) / fact * math.exp(up(lam * h, 1)), 2 * half + 12)
        rfull = up(m_n * math.exp(up(Hn * h, 1)), 6)
        vfull = up(absv0 + absc * math.exp(up(lam * h, 1)), 6)
        dA = up(dA + (tr * nA[1] + tv * nA[2] + (rfull * tv + tr * vfull) * nA[3])[:, None, None], 16) + TINY
        rate = up((Ahat[:, 0] + dA) @ flow + dA, 16) + TINY
        r_row, v_ex = ex["E"][:, 1, :], ex["v_d"]
        extra = {"r_row_rad": ex["E_rad"][:, 1, :], "v_d_rad": ex["v_d_rad"]}
    return {
        **extra,
        "delta": up(local + discrete, 1) + TINY if rigorous else local + discrete,
        "local": local,
        "discrete": discrete,
        "flow": flow,
        "rate": rate,
        "r_row": r_row,
        "v_d": v_ex,
    }


#: Heading cells propagated together (a fixed chunk: one compilation for every partition).
CELL_CHUNK = 16
#: The most cell-steps a run may take (minutes on a CPU).
MAX_CELL_STEPS = 20_000_000


def rounding_inputs(cfg: CertifyConfig, mats: np.ndarray) -> Rounding:
    """The :class:`Rounding` of ``cfg``: the exact model's distance from the float inputs, after
    checking the ranges the underflow argument needs (:data:`TINY`, :data:`MAX_ENTRY`)."""
    enc = upstream_enclosure(cfg)
    a, v_d, _ = upstream(cfg)
    big = max(np.abs(mats).max(), np.abs(a).max(), np.abs(v_d).max(), cfg.steps[1], cfg.pos_box, cfg.vel_box)
    big = max(big, cfg.psi_box, cfg.vc_max, float(np.abs(np.asarray(cfg.gains)).max()), 1 / cfg.r_d)
    if not big <= MAX_ENTRY:
        raise RuntimeError(
            f"an input of the tube is {big:.3g} in magnitude, above the {MAX_ENTRY:.3g} its rounding "
            "bound is proven for: cannot certify"
        )
    return Rounding(enc["a_rad"], enc["v_rad"], matrix_rounding(cfg, mats))


def _tube(cfg: CertifyConfig, speeds: np.ndarray, progress: bool = False, ode: bool = True, rounding=True):
    n, h = cfg.steps
    mats = jnp.asarray(system_matrices(cfg))
    lim = limit(cfg, np.asarray(mats))
    defect = ode_defect(cfg, np.asarray(mats), rigorous=rounding) if ode else None
    rnd = rounding_inputs(cfg, np.asarray(mats)) if rounding else None
    variants = (False, True) if cfg.basis == "modal" else (False,)
    runs = [
        _tube_in(cfg, speeds, mats, lim, basis(cfg, np.asarray(mats[0]), steady), progress, defect, rnd)
        for steady in variants
    ]
    totals = np.stack([r[0] for r in runs])  # (bases, cells, n + 1, k): each a sound bound
    best = np.argmin(totals, axis=0)[None]
    take = lambda i: np.take_along_axis(np.stack([r[i] for r in runs]), best, axis=0)[0]  # noqa: E731
    total, cen, dev = take(0), take(1), take(2)
    worst = np.argmax(total, axis=0)[None]
    pick = lambda a: np.take_along_axis(a, worst, axis=0)[0].T  # noqa: E731  (k, n + 1)
    t = np.arange(n + 1) * h
    pre = after_inputs(cfg, lim)
    after = np.min(np.stack([forever(cfg, pre, speeds, r[3], r[4]) for r in runs]), axis=0)
    if ode:  # for ever for both: RK4's steps and the ODE at every time
        after_ode = np.min(np.stack([forever(cfg, pre, speeds, r[3], r[4], ode=True) for r in runs]), axis=0)
        after = np.maximum(after, after_ode)
    interval = np.min(np.stack([r[5] for r in runs]), axis=0).max(axis=0).T  # (k, n + 1)
    return t, interval, pick(total), pick(cen), pick(dev), totals.shape[1], after


def _tube_in(
    cfg: CertifyConfig, speeds: np.ndarray, mats, lim: dict, T_blocks, progress: bool, ode=None, rnd=None
):
    """One basis's tube: per cell, step and speed the bound, its parts, and at t_final the bounds
    :func:`forever` starts from; with ``ode`` (:func:`ode_defect`) the model encloses the ODE at
    the steps too, and per cell, step and speed a bound on ``|p'|`` over the step after it."""
    T, blocks = T_blocks
    rigorous = rnd is not None
    T, S, w_T = coordinates(T, rigorous)  # (the same as propagate's)
    n_steps, h = cfg.steps
    C, Lp = position_map(cfg), initial_parts(cfg)
    c_blocks = jnp.asarray(position_blocks(C, T, blocks, w_T, rigorous))
    a, v_d, _ = upstream(cfg)
    defect = None if ode is None else jnp.asarray(ode["delta"])
    sys = Linear(mats, jnp.asarray(a), jnp.asarray(v_d), h, defect, rnd)
    centres, half = cells(cfg)
    if rigorous:
        half = covering_half(cfg, half)
    cs = np.array([[math.cos(p), math.sin(p)] for p in centres[:, 0]])  # glibc's, on the host
    dirs = jnp.asarray(_directions(cfg.directions))
    corners = jnp.asarray(np.array([[-1, -1], [-1, 1], [1, -1], [1, 1]]) * half)
    inflate = _inflate(cfg.directions, rigorous)
    w = jnp.asarray(weights(cfg, speeds))  # (k, 7)
    speeds_j = jnp.asarray(speeds)
    Cj = jnp.asarray(C)
    idx = jnp.asarray(_padded_index(blocks))
    absTinv = jnp.asarray(np.abs(S))
    # rows of X at t_final: the transient [I, -Z] X and the neutral part [0, I] X (4 + 5 rows)
    rows = np.concatenate([np.hstack([np.eye(4), -lim["Z"]]), np.eye(9)[4:]])
    # |R E w| <= sum_b ||R T[:, b]||_2 sum_j eps[b, j] |w_j| for the remainder E's columns
    block_T = [jnp.asarray(position_blocks(r, T, blocks, w_T, rigorous)) for r in (rows[:4], rows[4:])]
    rows = jnp.asarray(rows)

    def at_end(Psi, J, eps):
        """Per speed: bounds on |[I, -Z] X| and |[0, I] X| over the cell and the box (triangle
        inequality over w's coordinates; the first-order model's corners; the remainder's blocks).
        With ``rounding``: each column's computed norm raised for its depth, plus the products'
        ``gamma_9 |R| (|Psi| + sum_i half_i |J_i|)`` (a vector's 2-norm is at most its 1-norm)."""
        halfj = jnp.asarray(half)

        def part(R, c):
            cols = jnp.linalg.norm(R @ Psi, axis=0)  # (7,)
            cols = cols + sum(halfj[i] * jnp.linalg.norm(R @ J[i], axis=0) for i in range(2))
            if not rigorous:
                return w @ cols + w @ (c @ eps)  # (k,)
            absM = up(jnp.abs(Psi) + halfj[0] * jnp.abs(J[0]) + halfj[1] * jnp.abs(J[1]), 3)
            cols = up(cols, 16) + up(gamma(9) * jnp.sum(jnp.abs(R) @ absM, axis=0), 16)
            return up(w @ cols, 9) + up(w @ (c @ eps), 16) + TINY

        return part(rows[:4], block_T[0]), part(rows[4:], block_T[1])

    absC = jnp.asarray(np.abs(C))

    def emit(Psi, J, eps):
        # exact over w for each corner of the cell's dy (the first-order model is bilinear)
        M = Psi[None] + jnp.einsum("ci,ijk->cjk", corners, J)  # (4, 9, 7)
        g = jnp.einsum("dp,pj,cjk->cdk", dirs, Cj, M)
        h = support(g, cfg, speeds_j, rigorous)  # (4, D, k)
        if not rigorous:
            return jnp.max(h, axis=(0, 1)) * inflate, w @ (c_blocks @ eps)
        # g's rounding (gamma_16 |d| |C| (|Psi| + sum_i half_i |J_i|)), C's (1/r_d rounded) and
        # the support function's own (gamma_16; it is 1-Lipschitz in each g_j times w_j): gamma_56
        G1 = jnp.sum(absC @ up(jnp.abs(Psi) + half[0] * jnp.abs(J[0]) + half[1] * jnp.abs(J[1]), 3), axis=0)
        err = gamma(56) * up(w @ G1, 16)
        return up((jnp.max(h, axis=(0, 1)) + err) * inflate, 3), up(w @ (c_blocks @ eps), 16) + TINY

    Tj, absT = jnp.asarray(T), jnp.asarray(np.abs(T))
    member = np.zeros((9, len(blocks)))  # coordinate i of T^-1 X lies in block b
    for b, blk in enumerate(blocks):
        member[blk, b] = 1.0
    member = jnp.asarray(member)
    matsj = jnp.asarray(mats)
    dMj = jnp.asarray(rnd.dmats) if rigorous else None

    def block_norms_2(R):  # per block b: the spectral norm of R T[:, b] (R: 2 x 9)
        RT = jnp.pad(R @ Tj, ((0, 0), (0, 1)))[:, idx]  # (2, nb, 2)
        return _norm2x2(jnp.transpose(RT, (1, 0, 2)))

    def emit_ode(Psi, J, eps, ex):
        """``emit``'s, and a bound on ``|p'| = |C A(t) X(t)|`` over ``[t_n, t_n + h]``: exact over
        ``w`` for ``C A(r_c, v_d) (Psi + J dy)`` (``r_c`` the exact ``r_e(t_n)`` at the cell's
        centre), the remainder's blocks, ``r_e(t_n) - r_c`` times ``|C B X_n|`` by the triangle
        inequality, and the variation within the step ``|C| rate |X_n|`` entrywise."""
        centre_part, dev_part = emit(Psi, J, eps)
        row, v_n, rate, centre = ex[:4]
        r_c = row @ centre
        A_c = matsj[0] + r_c * matsj[1] + v_n * matsj[2] + r_c * v_n * matsj[3]
        B = matsj[1] + v_n * matsj[3]
        CA, CB = Cj @ A_c, Cj @ B
        M = Psi[None] + jnp.einsum("ci,ijk->cjk", corners, J)
        g = jnp.einsum("dp,pj,cjk->cdk", dirs, CA, M)
        lead = jnp.max(support(g, cfg, speeds_j, rigorous), axis=(0, 1)) * inflate
        lead = lead + w @ (block_norms_2(CA) @ eps)
        dr = jnp.abs(row) @ jnp.asarray(half)  # |r_e(t_n) - r_c| over the cell
        cols = jnp.linalg.norm(CB @ Psi, axis=0) + sum(
            half[i] * jnp.linalg.norm(CB @ J[i], axis=0) for i in range(2)
        )
        spread = dr * (w @ cols + w @ (block_norms_2(CB) @ eps))
        absX = (jnp.abs(Psi) + sum(half[i] * jnp.abs(J[i]) for i in range(2))) @ w.T  # (9, k)
        absX = absX + absT @ (member @ (eps @ w.T))
        vary = jnp.linalg.norm(absC @ rate @ absX, axis=0)  # (k,)
        if not rigorous:
            return centre_part, dev_part, lead + spread + vary
        # rounding: the inputs' radii times |X|, and the products' own
        row_rad, v_rad = ex[4], ex[5]
        absM = up(jnp.abs(Psi) + half[0] * jnp.abs(J[0]) + half[1] * jnp.abs(J[1]), 3)
        absX = up(
            absX + w_T * jnp.sum(absT, axis=1)[:, None] * jnp.sum(member @ (eps @ w.T), axis=0)[None], 4
        )
        aM, ar, av = jnp.abs(matsj), jnp.abs(r_c), jnp.abs(v_n)
        rr = up(row_rad @ (jnp.abs(centre) + half) + gamma(2) * (jnp.abs(row) @ jnp.abs(centre)), 4)
        R_, V_ = up(ar + dr + rr, 2), up(av + v_rad, 1)
        A_abs = up(aM[0] + R_ * aM[1] + V_ * aM[2] + R_ * V_ * aM[3] + dMj[0] + R_ * dMj[1], 6)
        A_abs = A_abs + up(V_ * dMj[2] + R_ * V_ * dMj[3], 3)
        rest = dMj[0] + R_ * dMj[1] + V_ * dMj[2] + R_ * V_ * dMj[3]
        rest = rest + rr * (aM[1] + V_ * aM[3]) + v_rad * (aM[2] + R_ * aM[3]) + gamma(4) * A_abs
        inputs = jnp.sum(absC @ up(rest, 12) @ absX, axis=0)  # (k,) >= the 2-norm of their product
        Bab = aM[1] + V_ * aM[3]
        own = gamma(64) * (w @ jnp.sum(absC @ A_abs @ absM, axis=0)) * inflate
        own = own + gamma(24) * dr * (w @ jnp.sum(absC @ Bab @ absM, axis=0))
        for K_, scale in ((A_abs, 1.0), (Bab, dr)):  # block norms of C K S^-1: rounding and W
            absK = up(absC @ K_ @ absT, 20)
            fro = up(jnp.sqrt(jnp.sum(absK**2)), 40) + TINY_NORM
            blocksum = jnp.sum(jnp.pad(absK, ((0, 0), (0, 1)))[:, idx], axis=(0, 2))  # (nb,)
            own = own + scale * (w @ ((gamma(24) * blocksum + fro * w_T) @ eps))
        vary = up(jnp.linalg.norm(absC @ rate @ absX, axis=0), 24) + TINY_NORM
        total = up(lead, 4) + up(spread, 24) + vary + up(inputs + own, 8)
        return centre_part, dev_part, up(total, 3) + TINY

    E0 = initial_remainder(Lp, half, rigorous)

    def run_cell(centre, cs):
        Psi0, J0, eps0 = initial_model(Lp, E0, absTinv, idx, cs, rigorous)
        if ode is None:
            stacked, last = propagate(sys, centre, half, Psi0, J0, eps0, T, blocks, emit, final=True)
            return stacked, at_end(*last)
        xs = (*ode_xs[:3], jnp.broadcast_to(centre, (n_steps + 1, 2)), *ode_xs[3:])
        stacked, last = propagate(
            sys, centre, half, Psi0, J0, eps0, T, blocks, emit_ode, final=True, emit_xs=xs
        )
        return stacked, at_end(*last)

    if ode is not None:
        rate = np.concatenate([ode["rate"], np.zeros((1, 9, 9))])  # (no step after t_final)
        ode_xs = (jnp.asarray(ode["r_row"]), jnp.asarray(ode["v_d"]), jnp.asarray(rate))
        if rigorous:
            ode_xs = (*ode_xs, jnp.asarray(ode["r_row_rad"]), jnp.asarray(ode["v_d_rad"]))

    from tqdm import tqdm

    kernel = jax.jit(jax.vmap(run_cell))
    chunk = min(CELL_CHUNK, len(centres))
    parts, ends = [], []
    bar = tqdm(total=len(centres), unit="cell", desc="tube", disable=None if progress else True)
    with bar:
        for s in range(0, len(centres), chunk):
            part = centres[s : s + chunk]
            cs_part = cs[s : s + chunk]
            out, end = kernel(jnp.asarray(pad_rows(part, chunk)), jnp.asarray(pad_rows(cs_part, chunk)))
            parts.append([np.asarray(o)[: len(part)] for o in out])
            ends.append([np.asarray(e)[: len(part)] for e in end])
            bar.update(len(part))
    cen = np.concatenate([p[0] for p in parts])
    dev = np.concatenate([p[1] for p in parts])
    transient = np.concatenate([e[0] for e in ends]).max(axis=0)  # (k,) over the cells
    neutral = np.concatenate([e[1] for e in ends]).max(axis=0)
    total = (cen + dev) * (1 + MARGIN) + MARGIN  # (cells, n + 1, k)
    if ode is None:
        return total, cen, dev, transient, neutral, total
    rate = np.concatenate([p[2] for p in parts])  # (cells, n + 1, k): |p'| over the step after t_n
    # |p(t)| on [t_{n-1}, t_n]: the larger end's bound plus half the step times |p'| there
    interval = total.copy()
    interval[:, 1:] = np.maximum(total[:, :-1], total[:, 1:]) + (h / 2) * rate[:, :-1] * (1 + MARGIN)
    return total, cen, dev, transient, neutral, interval


# -- sampled and searched trajectories of the same model ---------------------------------------

#: The uncertain inputs of a case, in this order.
CASE_NAMES = ("x_e0", "y_e0", "u_e0", "v_e0", "psi_e0", "r_e0", "V_C", "beta_C")


def draw(cfg: CertifyConfig, n: int, seed: int = 0, corners: bool = True) -> np.ndarray:
    """``n`` cases ``(n, 8)`` (:data:`CASE_NAMES`) drawn uniformly from the box and the current set
    (speed uniform in ``[0, vc_max]``), the first of them, with ``corners``, every corner of the
    six-dimensional box at the largest speed and 8 directions of the current (5 across its arc
    when it is not the full circle): 512 or 320 cases, at most ``n``."""
    rng = np.random.default_rng(seed)
    A, P, W = cfg.pos_box, cfg.psi_box, cfg.vel_box
    lim = np.array([A, A, W, W, P, W])
    beta_n = 8 if cfg.full_circle else 5
    betas = np.linspace(cfg.beta_min, cfg.beta_max, beta_n, endpoint=not cfg.full_circle)
    rows = []
    if corners:
        signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * 6, indexing="ij")).reshape(6, -1).T
        for b in betas:
            rows.append(
                np.column_stack([signs * lim, np.full(len(signs), cfg.vc_max), np.full(len(signs), b)])
            )
    rows = np.concatenate(rows)[:n] if rows else np.zeros((0, 8))
    m = n - len(rows)
    rand = np.column_stack(
        [
            rng.uniform(-1, 1, (m, 6)) * lim,
            rng.uniform(0, cfg.vc_max, m),
            rng.uniform(cfg.beta_min, cfg.beta_max, m),
        ]
    )
    return np.concatenate([rows, rand])


def engine_state(cases, cfg: CertifyConfig):
    """The engine's initial error state and per-case constants of ``cases`` (``(n, 8)``)."""
    c = jnp.asarray(cases, jnp.float64)
    x_e, y_e, u_e, v_e, psi_e, r_e, V, beta = (c[:, i] for i in range(8))
    _, k = registry.paper().prepare(engine_columns(cfg, V_C=V, beta_C=beta), cfg.dt, jnp)
    k = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), k)
    phi = beta - cfg.psi_d0 - psi_e
    x0 = ErrorState(
        x_e, y_e, jnp.cos(psi_e), jnp.sin(psi_e), psi_e, cfg.u_d + u_e, v_e, cfg.r_d + r_e,
        jnp.zeros_like(x_e), jnp.cos(phi), jnp.sin(phi),
    )  # fmt: skip
    return x0, k


def _step(x, k, h):
    return rk4_step(lambda y, k_: rhs(y, k_)[0], x, h, k)


def _run(x0, k, h, tail_from, steps):
    """RK4 from ``x0``: the largest ``|(x_e, y_e)|`` over the batch at every step, and each case's
    largest from step ``tail_from`` on (differentiable: the norm is smoothed at zero by 1e-15 m)."""

    def norm(x):
        return jnp.sqrt(x.x_e**2 + x.y_e**2 + 1e-30)

    def body(carry, i):
        x, tail = carry
        x = _step(x, k, h)
        p = norm(x)
        return (x, jnp.where(i + 1 >= tail_from, jnp.maximum(tail, p), tail)), jnp.max(p)

    p0 = norm(x0)
    (_, tail), peaks = jax.lax.scan(body, (x0, jnp.where(tail_from <= 0, p0, 0.0)), steps)
    return jnp.concatenate([jnp.max(p0)[None], peaks]), tail


_pos_run = jax.jit(_run)


def simulate_cases(cases, cfg: CertifyConfig, chunk: int = 8192) -> tuple[np.ndarray, np.ndarray]:
    """The engine's RK4 (float64, step ``dt``) on ``cases``: the largest ``|(x_e, y_e)|`` over the
    cases at every step ``(n+1,)``, and each case's largest over the tail window ``(len(cases),)``."""
    n, h = cfg.steps
    tail_from = tail_start(cfg.t_final, cfg.tail, h)
    steps = jnp.arange(n)
    peaks, tails = np.full(n + 1, -np.inf), []
    with jax.enable_x64(True):
        for s in range(0, len(cases), chunk):
            part = np.asarray(cases[s : s + chunk])
            pad = chunk - len(part) if len(cases) > chunk else 0
            part = pad_rows(part, len(part) + pad)
            x0, k = engine_state(part, cfg)
            p, tail = _pos_run(x0, k, jnp.float64(h), tail_from, steps)
            peaks = np.maximum(peaks, np.asarray(p))
            tails.append(np.asarray(tail)[: len(part) - pad])
    return peaks, np.concatenate(tails)


def _tail_values(cases, cfg: CertifyConfig):
    """Each case's largest ``|(x_e, y_e)|`` over the tail window (differentiable)."""
    n, h = cfg.steps
    x0, k = engine_state(cases, cfg)
    return _run(x0, k, jnp.float64(h), tail_start(cfg.t_final, cfg.tail, h), jnp.arange(n))[1]


@partial(jax.jit, static_argnames=("cfg",))
def _tails_and_grad(u, lo, span, cfg):
    """Each case's tail value at the unit-box point ``u`` and the gradient of each (one pass)."""
    vals, vjp = jax.vjp(lambda u_: _tail_values(lo + span * u_, cfg), u)
    return vals, vjp(jnp.ones_like(vals))[0]


def _limits(cfg: CertifyConfig) -> tuple[np.ndarray, np.ndarray]:
    A, P, W = cfg.pos_box, cfg.psi_box, cfg.vel_box
    lo = np.array([-A, -A, -W, -W, -P, -W, 0.0, cfg.beta_min])
    hi = np.array([A, A, W, W, P, W, cfg.vc_max, cfg.beta_max])
    return lo, hi


def box(cfg: CertifyConfig) -> Box:
    """The cases' inputs (:data:`CASE_NAMES`) as a :class:`~auvjax.studies.search.Box` in units of
    their ranges (the current's direction periodic when its arc is the full circle)."""
    lo, hi = _limits(cfg)
    scale = ("linear",) * 7 + ("periodic" if cfg.full_circle else "linear",)
    return Box(CASE_NAMES, tuple(map(float, lo)), tuple(map(float, hi)), scale, free="unit")


def worst_case(cfg: CertifyConfig, starts: np.ndarray, steps: int = 60, lr: float = 0.05) -> dict:
    """Gradient ascent of the tail's largest position error from ``starts`` (``(R, 8)`` cases),
    in units of the box (:func:`auvjax.studies.search.adam`, projected back onto the box after
    each step). Returns the best case, its value and the best value after each step."""
    space = box(cfg)
    lo, hi = _limits(cfg)
    key = _replace(cfg, vc_max=0.0, beta_min=0.0, beta_max=TWO_PI)  # what the simulation depends on
    with jax.enable_x64(True):
        lo_j, span_j = jnp.asarray(lo), jnp.asarray(hi - lo)
        u0 = space.encode(space.as_values(np.asarray(starts)))
        found = adam(
            lambda u: _tails_and_grad(u, lo_j, span_j, key),
            u0,
            steps=steps,
            lr=lr,
            maximize=True,
            project=space.project,
            final=True,
        )
        best_u = found.best_u[found.winner]
        case = np.array([float(v) for v in space.decode(jnp.asarray(best_u)).values()])
    return {
        "value": found.trace[-1],
        "case": dict(zip(CASE_NAMES, map(float, case), strict=True)),
        "history": found.trace[1:],
    }


def worst_found(
    cfg: CertifyConfig, samples: int = 2000, restarts: int = 8, steps: int = 40, seed: int = 0
) -> dict:
    """The largest tail position error found: ``samples`` cases (corners first) and gradient
    ascent from the best ``restarts`` of them. A lower bound on the true worst case."""
    cases = draw(cfg, samples, seed)
    peaks, tails = simulate_cases(cases, cfg)
    order = np.argsort(-tails)[:restarts]
    search = worst_case(cfg, cases[order], steps) if steps > 0 and restarts > 0 else {"value": -np.inf}
    sampled = float(tails.max())
    best = search if search["value"] > sampled else {
        "value": sampled, "case": dict(zip(CASE_NAMES, map(float, cases[np.argmax(tails)]), strict=True))
    }  # fmt: skip
    return {
        "sampled": sampled,
        "searched": float(search["value"]),
        "worst": best["value"],
        "worst_case": best["case"],
        "history": search.get("history", []),
        "peaks": peaks,
        "samples": len(cases),
    }


@jax.jit
def _series_run(x0, k, h, steps):
    def body(x, _):
        x = _step(x, k, h)
        return x, jnp.hypot(x.x_e, x.y_e)

    _, ps = jax.lax.scan(body, x0, steps)
    return jnp.concatenate([jnp.hypot(x0.x_e, x0.y_e)[None], ps])


def series(cases, cfg: CertifyConfig) -> np.ndarray:
    """``|(x_e, y_e)|`` of a few cases at every step, ``(n+1, len(cases))``."""
    n, h = cfg.steps
    with jax.enable_x64(True):
        x0, k = engine_state(np.atleast_2d(cases), cfg)
        return np.asarray(_series_run(x0, k, jnp.float64(h), jnp.arange(n)))


def reference_bounds(cfg: CertifyConfig, V_C) -> tuple[np.ndarray, np.ndarray]:
    """Theorem 1's Lyapunov ultimate bound and the analytic asymptotic gain's bound at ``V_C``."""
    from ..systems import theorem

    g = Gains(*(float(x) for x in cfg.gains))
    return (
        theorem.lyapunov_bound(g, cfg.r_d, V_C, cfg.vehicle),
        theorem.analytic_bound(g, cfg.r_d, V_C, cfg.vehicle),
    )


SOUNDNESS = (
    "For every case in the box and the current set, |(x_e, y_e)| of the paper's nominal loop, both "
    "as the engine integrates it (classical RK4 at the step dt, at every step time) and as the ODE "
    "evolves (at every time, RK4's truncation error and the times between steps enclosed), is at "
    "most pos_err_bound over each stretch of time from 0 to t_final and at most ultimate_bound from "
    "t_final - tail on, for ever; floating-point rounding is enclosed throughout (a-priori bounds, "
    "exact rationals and interval arithmetic; a further relative margin of {margin:g} on the tube)."
)
#: Everything a tube's guarantee can cover, by name (``covers`` in ``certify.json``: what the
#: default tube does, :attr:`Tube.covers`).
GUARANTEES = ("rk4-steps", "ode", "rounding", "for-ever")


def tube_record(cfg: CertifyConfig, tb: Tube, save_points: int = 1000) -> dict:
    """The JSON record of a tube: times, the bound over each stretch of steps, the ultimate
    bound, its parts over the tail, the soundness statement, the settings and the wall time."""
    n = len(tb.t) - 1
    every = max(1, math.ceil(n / save_points))
    ends = np.arange(0, n + 1, every)
    ends = ends if ends[-1] == n else np.append(ends, n)
    starts = np.concatenate([[0], ends[:-1] + 1])
    between = np.array([tb.bound[s : e + 1].max() for s, e in zip(starts, ends, strict=True)])
    tail = np.arange(len(tb.t)) >= tail_start(cfg.t_final, cfg.tail, cfg.steps[1])
    lyap, analytic = reference_bounds(cfg, cfg.vc_max)
    return {
        "t": tb.t[ends].tolist(),
        "pos_err_bound": between.tolist(),
        "ultimate_bound": tb.ultimate(cfg.tail),
        "window_bound": tb.window(cfg.tail),
        "bound_after_t_final": tb.after if math.isfinite(tb.after) else None,
        "tail": cfg.tail,
        "soundness": SOUNDNESS.format(margin=MARGIN),
        "covers": tb.covers,
        "not_covered": [g for g in GUARANTEES if g not in tb.covers],
        "lyapunov_bound": float(lyap),
        "analytic_bound": float(analytic),
        "tail_parts": {
            "exact_in_w": float(tb.centre[tail].max()),
            "heading_remainder": float(tb.deviation[tail].max()),
        },
        "settings": settings(cfg),
        "partitions": list(cfg.partitions),
        "cells": tb.cells,
        "wall_time_s": tb.seconds,
    }


#: The most trajectory-steps the checks of a tube may simulate (minutes on a CPU).
MAX_CHECK_STEPS = 2_000_000_000
#: The most restart-steps the gradient search may keep for its backward pass (memory).
MAX_RESTART_STEPS = 4_000_000
#: The largest currents of the sandwich when none are given, as multiples of ``vc_max``.
SANDWICH = (0.25, 0.5, 1.0, 2.5, 5.0)


@dataclass(frozen=True)
class Checks:
    """How a tube is checked: ``samples`` engine trajectories from the box (corners first), a
    gradient search from the worst ``restarts`` of them for ``search_steps`` steps, and the
    sandwich (found <= certified <= Lyapunov) at the largest currents ``sandwich`` [m/s] (None:
    :data:`SANDWICH` times ``vc_max``)."""

    samples: int = 2000
    restarts: int = 8
    search_steps: int = 40
    sandwich: tuple[float, ...] | None = None
    seed: int = 0

    def speeds(self, cfg: CertifyConfig) -> tuple[float, ...]:
        if self.sandwich is not None:
            return tuple(float(v) for v in self.sandwich)
        return tuple(round(f * cfg.vc_max, 6) for f in SANDWICH)

    def validate(self, cfg: CertifyConfig) -> None:
        """Refuse checks out of range, or that would take too long or too much memory."""
        if self.samples < 1:
            raise InvalidInput(f"{{samples}} must be >= 1, got {self.samples}", "samples")
        if not 0 <= self.restarts <= self.samples:
            raise InvalidInput(
                f"{{restarts}} must be between 0 and {{samples}} = {self.samples}, got {self.restarts}",
                "restarts",
                names=("samples",),
            )
        if not 0 <= self.search_steps <= 10_000:
            raise InvalidInput(
                f"{{search_steps}} must be between 0 and 10000, got {self.search_steps}", "search_steps"
            )
        speeds = self.speeds(cfg)
        if any(not (math.isfinite(v) and v >= 0) for v in speeds):
            raise InvalidInput(f"{{sandwich}} speeds must be finite and >= 0 m/s, got {speeds}", "sandwich")
        if len(speeds) > 50:
            raise InvalidInput(f"{{sandwich}} takes at most 50 speeds, got {len(speeds)}", "sandwich")
        n = cfg.steps[0]
        if self.search_steps and self.restarts * n > MAX_RESTART_STEPS:
            raise InvalidInput(
                f"{{restarts}} {self.restarts} x {n:,} steps: the gradient search keeps every step of its "
                f"restarts for the backward pass, at most {MAX_RESTART_STEPS:,} restart-steps; use fewer "
                "{restarts} or {search_steps} 0",
                "restarts",
            )
        work = self.samples * n * (1 + len(speeds))
        if work > MAX_CHECK_STEPS:
            raise InvalidInput(
                f"{{samples}} {self.samples:,} x {n:,} steps x {1 + len(speeds)} speeds is {work:,} "
                f"trajectory-steps to check, more than {MAX_CHECK_STEPS:,} (minutes on a CPU): use fewer "
                "{samples} or {sandwich} speeds",
                "samples",
            )


def certify(cfg: CertifyConfig, checks: Checks = Checks(), on_tube=None, progress: bool = False) -> dict:
    """The tube of ``cfg``, its check against sampled engine trajectories and a gradient search,
    and the sandwich (found <= certified <= Lyapunov) at the checks' speeds. ``on_tube(record)``
    is called with the tube's record as soon as it is computed (so a caller can keep it if the
    checks are interrupted); ``progress``: a bar over the tube's cells. Returns ``{"tube", "found",
    "record", "stability"}``."""
    cfg.validate()
    checks.validate(cfg)
    speeds = (cfg.vc_max, *checks.speeds(cfg))
    samples, restarts, steps, seed = checks.samples, checks.restarts, checks.search_steps, checks.seed
    all_tubes = tubes(cfg, speeds, progress)
    tb = all_tubes[0]
    record = tube_record(cfg, tb)
    if on_tube is not None:
        on_tube(record)
    found = worst_found(cfg, samples, restarts, steps, seed)
    slack = tb.bound - found["peaks"]
    rows = []
    for V, t_V in zip(speeds[1:], all_tubes[1:], strict=True):
        c = _replace(cfg, vc_max=V)
        f_V = worst_found(c, samples, restarts, steps, seed)
        ly, an = reference_bounds(c, V)
        rows.append(
            {
                "V_C": float(V),
                "found": f_V["worst"],
                "certified": t_V.ultimate(c.tail),
                "lyapunov": float(ly),
                "analytic": float(an),
            }
        )
    inside = bool(np.all(slack >= 0))
    diagnosis = diagnose(cfg, tb, inside)
    ultimate = record["ultimate_bound"] if diagnosis.converges else None
    record.update(
        {
            "stability": diagnosis.to_dict(),
            "ultimate_bound": ultimate,
            "tail_max_of_tube": record["window_bound"],  # (a bound over the finite window only)
            "found": {k: found[k] for k in ("sampled", "searched", "worst", "worst_case", "samples")},
            "ratio_to_found": (
                ultimate / found["worst"] if ultimate is not None and found["worst"] > 0 else None
            ),
            "samples_inside": inside,
            "smallest_slack": float(slack.min()),
            "sandwich": rows if diagnosis.converges else [],
        }
    )
    return {"tube": tb, "found": found, "record": record, "stability": diagnosis}


#: How much the tube may grow from the window before the tail to the tail and still count as
#: contracting (a steady periodic bound repeats; a remainder that still shrinks only lowers it).
GROWTH_TOL = 1e-3


def tube_growth(tb: Tube, tail: float) -> float:
    """The tube's largest value over the tail window over its largest over the window of the same
    length just before it (the whole run before the tail if shorter); > 1 where it grows."""
    h = tb.t[1] - tb.t[0]
    start = tail_start(tb.t[-1], tail, h)
    before = tb.bound[max(0, start - (len(tb.t) - start)) : start]
    if before.size == 0:
        return math.nan
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(tb.bound[start:].max() / before.max())


def diagnose(cfg: CertifyConfig, tb: Tube, samples_inside: bool = True):
    """The stability verdict behind an ultimate bound (:mod:`auvjax.studies.stability`): the loop's
    linearisation, the horizon (the slowest mode decays by e^-12 before the tail window, as
    :func:`auvjax.studies.iss.horizon` asks), and the tube itself: finite, and not growing into the
    tail (:func:`tube_growth`); and every sampled trajectory inside it."""
    from . import iss, stability

    prior = stability.of_gains(cfg.gains, cfg.r_d, cfg.vehicle)
    growth = tube_growth(tb, cfg.tail)
    finite = bool(np.all(np.isfinite(tb.bound)))
    _, _, short = iss.horizon(cfg.gains, cfg.r_d, cfg.vehicle, cfg.t_final, cfg.tail)
    evidence = {**prior.evidence, "tube_finite": finite, "tube_growth_into_tail": growth}
    evidence["bound_after_t_final"] = tb.after if math.isfinite(tb.after) else None
    evidence["samples_inside"] = samples_inside
    if prior.verdict == "does-not-converge":
        return stability.Stability(
            prior.verdict, prior.reason + ": no ultimate bound exists", evidence, prior.helps
        )
    if not finite:
        return stability.Stability("does-not-converge", "the tube is not finite: no ultimate bound", evidence)
    if not growth <= 1 + GROWTH_TOL:
        return stability.Stability(
            "does-not-converge",
            f"the tube grows into the tail window (x{growth:.4g} over the window before it): it does not "
            "contract, so no ultimate bound exists",
            evidence,
        )
    if not math.isfinite(tb.after):
        return stability.Stability(
            "undecided",
            "no invariant set after t_final was found (what is left of the transient is too "
            "large): the window's bound is not one for ever",
            evidence,
            ("a longer {t_final}",),
        )
    if not samples_inside:
        return stability.Stability(
            "undecided",
            "a sampled trajectory left the tube: the certificate is wrong here (please report it)",
            evidence,
        )
    if short:
        return stability.Stability(
            "undecided",
            "the horizon is too short for the slowest linear mode to decay before the tail window: the "
            "tail's bound may still hold a transient",
            evidence,
            ("leave {t_final} and {tail} out to have them chosen",),
        )
    return stability.Stability(
        "converges", prior.reason + "; the tube contracts into the tail window", evidence
    )


def write(result: dict, cfg: CertifyConfig, checks: Checks, out, base: dict | None = None) -> list[str]:
    """``certify.json``, ``tube.png`` (the tube, the sampled peaks, 24 sampled and the worst
    found trajectories) and, with a sandwich, ``sandwich.png``. Returns the files written."""
    import json

    import pandas as pd

    from ..viz import plots
    from .scenarios import vehicle_line

    rec, tb, found = result["record"], result["tube"], result["found"]
    line = vehicle_line(dict(base or {}))
    (out / "certify.json").write_text(json.dumps(rec, indent=2, default=float) + "\n")
    cases = draw(cfg, checks.samples, checks.seed)
    shown = series(cases[np.linspace(0, len(cases) - 1, 24).astype(int)], cfg)
    worst = series(np.array([list(found["worst_case"].values())]), cfg)[:, 0]
    ultimate = (
        f"ultimate bound {rec['ultimate_bound']:.4g} m"
        if rec["ultimate_bound"] is not None
        else f"NO ultimate bound ({rec['stability']['verdict']}: the tube bounds [0, t_final] only)"
    )
    title = (
        f"certified tube: |x_e|, |y_e| <= {cfg.pos_box:g} m, |psi_e| <= {cfg.psi_box:g} rad, "
        f"|u_e|, |v_e|, |r_e| <= {cfg.vel_box:g}, V_C <= {cfg.vc_max:g} m/s; {ultimate}, worst found "
        f"{found['worst']:.4g} m, Lyapunov {rec['lyapunov_bound']:.4g} m; {line}"
    )
    fig, _ = plots.tube(tb.t, tb.bound, found["peaks"], shown, worst, cfg.tail, rec["lyapunov_bound"], title)
    plots.save(fig, out / "tube.png")
    written = ["certify.json", "tube.png"]
    if rec["sandwich"]:
        fig, _ = plots.sandwich(
            pd.DataFrame(rec["sandwich"]),
            f"ultimate bound from t = {cfg.t_final - cfg.tail:.3g} s on, for ever (the ODE and RK4's "
            f"steps), across V_C (box as in tube.png; {line})",
        )
        plots.save(fig, out / "sandwich.png")
        written.append("sandwich.png")
    return written


def nominal_only(spec, where: str = "the spec") -> None:
    """Refuse a spec (read from ``where``) whose loop is not the one certified (the paper's,
    nominal): a tube covers neither stressors nor another controller."""
    from ..systems import inputs
    from ..systems.disturbance import features

    base = dict(spec.base)
    on = [name for name, active in features(base)._asdict().items() if active]
    on += [n for n in inputs.FACTORS if inputs.active(base, n)]
    if spec.system.controllers != (registry.yang_li.NAME,):
        on.append(f"controller {', '.join(spec.system.controllers)}")
    if on:
        raise InvalidInput(
            f"{where}: auvjax certify covers the paper's nominal loop only; the spec's loop has "
            f"{', '.join(on)} (saturation, model error, estimates, noise and other controllers are "
            "not certified: remove them from [base] / [system])"
        )


#: The inputs a spec's ``[base]`` may set that a tube honours: the vehicle, ``u_d``, the gains,
#: ``r_d``, the reference's initial heading, and its position (the errors do not depend on it).
HONOURED = (*Vehicle._fields, "u_d", *Gains._fields, "r_d", "psi_d0", "x_d0", "y_d0")


def honoured(base: dict, where: str = "the spec") -> None:
    """Refuse inputs of ``base`` that a tube would silently ignore: the point initial state and
    current (a tube covers a box and a current set instead), and a reference with ``v_d0 != 0``
    (the tube's reference starts at ``v_d(0) = 0``). Stressors are :func:`nominal_only`'s."""
    from ..systems import inputs

    if float(base.get("v_d0", 0.0)) != 0.0:
        raise InvalidInput(
            f"{where}: auvjax certify's reference starts with v_d0 = 0; the spec sets v_d0 = "
            f"{float(base['v_d0']):g} (remove it from [base])"
        )
    ignored = [k for k in base if k not in HONOURED and k != "v_d0" and k not in inputs.STRESSOR_NAMES]
    if ignored:
        raise InvalidInput(
            f"{where}: auvjax certify would ignore [base] {', '.join(ignored)}: a tube covers a box of "
            "initial errors (--pos-box, --psi-box, --vel-box) and a current set (--vc-max, --beta-min, "
            f"--beta-max); it honours {', '.join(HONOURED)} (remove the others)"
        )


def _replace(cfg: CertifyConfig, **kw) -> CertifyConfig:
    import dataclasses

    return dataclasses.replace(cfg, **kw)


def settings(cfg: CertifyConfig) -> dict:
    """``cfg`` as plain JSON values."""
    d = cfg.to_dict()
    d["gains"] = {k: float(v) for k, v in cfg.gains._asdict().items()}
    d["vehicle"] = {k: float(v) for k, v in cfg.vehicle._asdict().items()}
    d["partitions"] = list(cfg.partitions)
    d["steps"] = cfg.steps[0]
    return d

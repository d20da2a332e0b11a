"""sympy re-derives the Lyapunov argument of Theorem 1 from the reduced position subsystem."""

import sympy as sp

y_e, z, v_e, z_u, u_c = sp.symbols("y_e z v_e z_u u_c", real=True)
k1, k2, k3, r_d, m11, m22, d22 = sp.symbols("k1 k2 k3 r_d m11 m22 d22", positive=True)


def reduced(k2=k2):
    """docs/model.md's reduced subsystem (heading converged: psi_e = r_e = 0, r = r_d)."""
    return sp.Matrix(
        [
            -k1 * r_d * y_e - r_d * z + v_e,
            r_d * (1 + k1**2) * y_e + (k1 * r_d - k2) * z + z_u - k1 * v_e + 2 * u_c,
            (m11 / m22) * r_d * k2 * z - (d22 / m22) * v_e - (m11 / m22) * r_d * z_u,
            -z + (m22 / m11) * v_e - k3 * z_u,
        ]
    )


V2 = y_e**2 / 2 + z**2 / 2 + m22**2 / (2 * m11**2 * r_d) * v_e**2 + z_u**2 / 2
X = sp.Matrix([y_e, z, v_e, z_u])


def V2_rate(k2=k2):
    return sp.expand((sp.Matrix([V2]).jacobian(X) * reduced(k2))[0])


def test_V2_rate_identity():
    spec = (
        -k1 * r_d * y_e**2
        + y_e * v_e
        + k1**2 * r_d * y_e * z
        - (k2 - k1 * r_d) * z**2
        + (k2 * m22 / m11 - k1) * z * v_e
        - (m22 * d22 / (m11**2 * r_d)) * v_e**2
        - k3 * z_u**2
        + 2 * z * u_c
    )
    assert sp.simplify(V2_rate() - spec) == 0


def test_choice_10_kills_the_z_v_e_cross_term():
    tied = V2_rate(k2=k1 * m11 / m22)
    assert sp.simplify(sp.Poly(tied, z, v_e).coeff_monomial(z * v_e)) == 0
    # and no other choice of k2 does
    coeff = sp.Poly(V2_rate(), z, v_e).coeff_monomial(z * v_e)
    assert sp.solve(sp.Eq(coeff, 0), k2) == [k1 * m11 / m22]


def completed_squares():
    """The paper's completed squares under (10), with c = k2 - k1 r_d."""
    c = k1 * m11 / m22 - k1 * r_d
    a = m22 * d22 / (m11**2 * r_d)
    b = m11**2 * r_d / (2 * m22 * d22)
    Q = k1 * r_d - m11**2 * r_d / (4 * m22 * d22) - k1**4 * r_d**2 / (2 * c)
    form = (
        -a * (v_e - b * y_e) ** 2
        - (c / 2) * (z - k1**2 * r_d / c * y_e) ** 2
        - Q * y_e**2
        - (c / 2) * z**2
        + 2 * z * u_c
        - k3 * z_u**2
    )
    return form, Q


def test_completed_squares_equal_V2_rate_under_10():
    form, _ = completed_squares()
    assert sp.simplify(sp.expand(form) - V2_rate(k2=k1 * m11 / m22)) == 0


def test_condition_12_is_the_completed_square_condition():
    """Q > 0 (the remaining y_e^2 coefficient) <=> C(k1, r_d) > 0 when 0 < r_d < m11/m22."""
    _, Q = completed_squares()
    C = 4 * m22 * d22 * (m11 - m22 * r_d) * k1 - 2 * r_d * m22**2 * d22 * k1**3 - m11**2 * (m11 - m22 * r_d)
    multiplier = 4 * m22 * d22 * (m11 - m22 * r_d) / r_d
    assert sp.simplify(Q * multiplier - C) == 0
    # the multiplier is positive exactly on the theorem's range 0 < r_d < m11/m22
    r = sp.Symbol("r", real=True)
    paper = {m11: 50, m22: sp.Rational(3143, 100), d22: 262, r_d: r}
    positive = sp.solve_univariate_inequality(multiplier.subs(paper) > 0, r, relational=False)
    assert positive == sp.Interval.open(0, sp.Rational(50) / sp.Rational(3143, 100))


def test_iss_step_inequality():
    """-(c/2) z^2 + 2 z u_c <= -(1 - theta)(c/2) z^2 when |u_c| <= V_C and |z| >= 4 V_C/(theta c)."""
    theta, c, V_C = sp.symbols("theta c V_C", positive=True)
    # worst case u_c = V_C sign(z); slack = LHS - RHS = 2 V_C |z| - theta c z^2 / 2 is concave
    # in |z|, zero at the threshold and decreasing beyond it, so LHS <= RHS there.
    zz = sp.Symbol("zz", positive=True)
    slack = -(c / 2) * zz**2 + 2 * zz * V_C + (1 - theta) * (c / 2) * zz**2
    assert sp.simplify(slack.subs(zz, 4 * V_C / (theta * c))) == 0
    assert sp.simplify(sp.diff(slack, zz).subs(zz, 4 * V_C / (theta * c))) == -2 * V_C

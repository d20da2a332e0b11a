"""Path geometry (auvjax.systems.paths) against exact geometry: lengths, headings, leg starts,
the corners' fillets, unit speed along the path, curvature bounded by 1 / R, and the cross-track
distance of points placed at a known offset."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from auvjax.systems import paths
from auvjax.systems.schema import InvalidInput


@pytest.fixture(autouse=True)
def _x64():
    with jax.enable_x64(True):
        yield


def _dense(path, n=20001):
    p = jnp.asarray(path)
    s = jnp.linspace(0.0, float(paths.starts(p)[-1]), n)
    return p, s, paths.pose(p, s)


@pytest.mark.parametrize("R", [None, 15.0, 4.0])
def test_a_lawnmower_has_the_exact_length_legs_and_turns(R):
    L, w, legs, psi0 = 120.0, 30.0, 5, 0.7
    p = paths.lawnmower(3.0, -4.0, psi0, legs=legs, leg_length=L, leg_spacing=w, turn_radius=R)
    r = w / 2 if R is None else R
    total = legs * L + (legs - 1) * (math.pi * r + (w - 2 * r))
    assert float(paths.starts(jnp.asarray(p))[-1]) == pytest.approx(total, rel=1e-14)
    straight = p[p[:, 3] == 0]
    legs_ = straight[straight[:, 4] == L]
    assert len(legs_) == legs
    for k, leg in enumerate(legs_):  # headings alternate; starts k spacings to port
        assert math.isclose(math.cos(leg[2] - psi0 - math.pi * (k % 2)), 1.0, abs_tol=1e-15)
        port = np.array([-math.sin(psi0), math.cos(psi0)])
        ahead = np.array([math.cos(psi0), math.sin(psi0)])
        start = np.array([3.0, -4.0]) + k * w * port + (L if k % 2 else 0.0) * ahead
        assert np.allclose(leg[:2], start, atol=1e-12)
    turns = p[p[:, 3] != 0]
    per_turn = 1 if R in (None, 15.0) else 2  # a semicircle, or two quarters and a connector
    assert np.allclose(np.abs(turns[:, 3]), 1 / r) and len(turns) == (legs - 1) * per_turn


@pytest.mark.parametrize(
    "path",
    [
        paths.lawnmower(0.0, 0.0, 0.3, legs=4, leg_length=100.0, leg_spacing=30.0, turn_radius=10.0),
        paths.waypoints([[0, 0], [100, 0], [100, 100], [0, 150], [-20, 40]], 15.0),
        paths.line(1.0, 2.0, -2.5, 80.0),
    ],
)
def test_the_pose_is_continuous_at_unit_speed_with_bounded_turn_rate(path):
    p, s, (x, y, psi, kappa) = _dense(path)
    ends = paths.end_points(path)  # each segment's end is the next one's start, heading included
    assert np.all(np.abs(ends[:-1, :2] - path[1:, :2]) < 1e-12)
    assert np.all(np.abs(np.angle(np.exp(1j * (ends[:-1, 2] - path[1:, 2])))) < 1e-13)
    dpose = jax.vmap(jax.jacfwd(lambda t: jnp.stack(paths.pose(p, t)[:3])))(s)
    speed = jnp.hypot(dpose[:, 0], dpose[:, 1])
    assert float(jnp.abs(speed - 1).max()) < 1e-12  # d(x, y)/ds is the unit tangent
    assert np.allclose(dpose[:, 0], jnp.cos(psi)) and np.allclose(dpose[:, 1], jnp.sin(psi))
    R_min = 1 / max(np.abs(path[:, 3]).max(), 1e-300)
    assert float(jnp.abs(dpose[:, 2]).max()) <= 1 / R_min + 1e-12  # psi' = kappa <= 1 / R per metre
    assert bool(jnp.all(jnp.isfinite(dpose)))


def test_waypoint_corners_are_rounded_by_tangent_arcs():
    pts = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]])
    R = 20.0
    p = paths.waypoints(pts, R)
    arc = p[p[:, 3] != 0][0]
    assert arc[3] == pytest.approx(1 / R) and arc[4] == pytest.approx(R * math.pi / 2)
    assert np.allclose(arc[:2], [100.0 - R, 0.0])  # starts R tan(45 deg) before the corner
    # the arc's middle is R (1 / cos(theta / 2) - 1) from the corner
    x, y, _, _ = paths.pose(jnp.asarray(p), p[0, 4] + arc[4] / 2)
    assert math.hypot(float(x) - 100, float(y)) == pytest.approx(R * (math.sqrt(2) - 1), rel=1e-13)


def test_cross_track_is_the_signed_offset_and_the_arc_length():
    path = paths.lawnmower(0.0, 0.0, 0.3, legs=3, leg_length=100.0, leg_spacing=30.0, turn_radius=10.0)
    p, s, (x, y, psi, _) = _dense(path, 4001)
    e, s_near, _ = paths.cross_track(p, x, y)
    assert float(jnp.abs(e).max()) < 1e-12 and float(jnp.abs(s_near - s).max()) < 1e-9
    for d in (2.0, -3.0):  # within the turns' radius of the path: the same point is the nearest
        e, s_near, _ = paths.cross_track(p, x - d * jnp.sin(psi), y + d * jnp.cos(psi))
        assert float(jnp.abs(e - d).max()) < 1e-11 and float(jnp.abs(s_near - s).max()) < 1e-9
    e, _, _ = paths.cross_track(jnp.asarray(paths.line(0, 0, 0, 100)), jnp.array([-3.0]), jnp.array([4.0]))
    assert float(e[0]) == pytest.approx(5.0)  # before the start: the distance to it


@pytest.mark.parametrize(
    "make, says",
    [
        (lambda: paths.lawnmower(legs=3, leg_spacing=20.0, turn_radius=11.0), "turn_radius must be at most"),
        (lambda: paths.lawnmower(legs=2.5), "legs must be an integer"),
        (lambda: paths.lawnmower(leg_length=-1.0), "leg_length must be a finite number > 0"),
        (lambda: paths.waypoints([[0, 0], [0, 0], [1, 1]]), "are the same point"),
        (lambda: paths.waypoints([[0, 0], [10, 0], [0, 0]]), "reverses"),
        (lambda: paths.waypoints([[0, 0], [10, 0], [10, 10]], 20.0), "too large for the leg"),
        (lambda: paths.waypoints([[0, 0]]), "at least two finite points"),
        (lambda: paths.waypoints([[0, 0], [10, 0], [10, 10]], 0.0), "turn_radius must be > 0 m"),
        (lambda: paths.line(psi0=float("nan")), "psi_d0 must be a finite number"),
    ],
)
def test_nonsense_paths_are_refused_in_one_line(make, says):
    with pytest.raises(InvalidInput) as info:
        make()
    assert says in str(info.value) and "\n" not in str(info.value)

"""offboard.core.trajectory: analytic derivatives against finite differences, closed forms,
waypoint timing, and the factory."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from offboard.core.params import TrajectoryConfig
from offboard.core.trajectory import (
    MIN_JERK_PEAK_TO_MEAN_SPEED,
    CircleTrajectory,
    FigureEightTrajectory,
    HoverTrajectory,
    PaperTrajectory,
    TimeShiftedTrajectory,
    Trajectory,
    WaypointTrajectory,
    make_trajectory,
)
from offboard.core.types import Reference

H = 1e-4  # finite-difference step [s]
RTOL = 1e-5
ATOL = 1e-6

FIELDS = ("pos_ned_m", "vel_ned_m_s", "acc_ned_m_s2", "jerk_ned_m_s3", "snap_ned_m_s4")

CENTER = (1.0, -2.0, -3.0)


def _waypoints() -> WaypointTrajectory:
    pts = [
        (0.0, 0.0, -2.0),
        (10.0, 0.0, -2.0),
        (10.0, 4.0, -5.0),
        (10.0, 4.0, -5.0),
        (9.5, 4.0, -5.0),
    ]
    return WaypointTrajectory(pts, cruise_speed_m_s=2.0, yaw_rad=0.3)


# name -> (trajectory, sample times [s]); times stay more than H away from the points where
# a derivative of the highest order checked (snap) is not differentiable (ramp start/end,
# waypoints), and the ramped/waypoint cases are continuity-checked at those points below.
def _cases() -> dict[str, tuple[Trajectory, np.ndarray]]:
    grid = np.linspace(0.013, 29.7, 157)
    ramp = 3.0
    ramp_grid = np.concatenate(
        [np.linspace(0.011, ramp - 0.011, 61), np.linspace(ramp + 0.011, 20.0, 61)]
    )
    wp = _waypoints()
    bounds = np.concatenate([[0.0], np.cumsum(wp.segment_times_s)])
    wp_grid = np.concatenate(
        [np.linspace(a + 0.01, b - 0.01, 40) for a, b in zip(bounds[:-1], bounds[1:])]
    )
    return {
        "paper": (PaperTrajectory(yaw_rad=0.2), np.linspace(-5.0, 80.0, 171)),
        "hover": (HoverTrajectory(CENTER), grid),
        "circle": (CircleTrajectory(CENTER, 2.0, 5.0), np.linspace(-4.0, 12.0, 161)),
        "circle_ramp": (CircleTrajectory(CENTER, 2.0, 5.0, ramp_s=ramp), ramp_grid),
        "figure8": (FigureEightTrajectory(CENTER, 3.0, 6.0), np.linspace(-4.0, 12.0, 161)),
        "figure8_ramp": (FigureEightTrajectory(CENTER, 3.0, 6.0, ramp_s=ramp), ramp_grid),
        "waypoints": (wp, wp_grid),
        "shifted_circle_ramp": (
            TimeShiftedTrajectory(CircleTrajectory(CENTER, 2.0, 5.0, ramp_s=ramp), 1.5),
            ramp_grid - 1.5,
        ),
    }


CASES = _cases()


def _assert_ref_close(a: Reference, b: Reference, atol: float = 1e-12) -> None:
    for name in FIELDS:
        np.testing.assert_allclose(
            getattr(a, name), getattr(b, name), rtol=0.0, atol=atol, err_msg=name
        )
    assert a.yaw_rad == b.yaw_rad
    assert a.yaw_rate_rad_s == b.yaw_rate_rad_s
    assert a.yaw_acc_rad_s2 == b.yaw_acc_rad_s2


@pytest.mark.parametrize("name", sorted(CASES))
def test_each_derivative_is_the_central_difference_of_the_one_below(name):
    traj, times = CASES[name]
    checked = 0
    for t in times:
        t = float(t)
        lo, mid, hi = traj.sample(t - H), traj.sample(t), traj.sample(t + H)
        for lower, upper in zip(FIELDS[:-1], FIELDS[1:]):
            fd = (getattr(hi, lower) - getattr(lo, lower)) / (2.0 * H)
            exact = getattr(mid, upper)
            assert exact.shape == (3,)
            np.testing.assert_allclose(
                exact, fd, rtol=RTOL, atol=ATOL, err_msg=f"{name}: {upper} at t={t}"
            )
            checked += 1
    assert checked == 4 * len(times)


@pytest.mark.parametrize("name", sorted(CASES))
def test_yaw_is_constant_and_all_vectors_finite(name):
    traj, times = CASES[name]
    yaw0 = traj.sample(float(times[0])).yaw_rad
    for t in times[::7]:
        ref = traj.sample(float(t))
        assert ref.yaw_rad == yaw0
        assert ref.yaw_rate_rad_s == 0.0 and ref.yaw_acc_rad_s2 == 0.0
        for f in FIELDS:
            assert np.all(np.isfinite(getattr(ref, f)))


def test_sample_returns_fresh_arrays():
    traj = HoverTrajectory(CENTER)
    a = traj.sample(0.0)
    a.pos_ned_m[0] = 99.0
    assert traj.sample(0.0).pos_ned_m[0] == CENTER[0]


@pytest.mark.parametrize("name", sorted(CASES))
def test_non_finite_time_is_rejected(name):
    traj, _ = CASES[name]
    for bad in (math.nan, math.inf):
        with pytest.raises(ValueError, match="t_s"):
            traj.sample(bad)


# --- paper ---------------------------------------------------------------------------------

@pytest.mark.parametrize("t", [0.0, 1.0, 7.5, 15.0, 31.4159, 60.0])
def test_paper_matches_closed_form(t):
    ref = PaperTrajectory().sample(t)
    np.testing.assert_allclose(
        ref.pos_ned_m, [4 * math.cos(0.1 * t), 4 * math.cos(0.2 * t), -(t / 15 + 1)], atol=1e-14
    )
    np.testing.assert_allclose(
        ref.vel_ned_m_s, [-0.4 * math.sin(0.1 * t), -0.8 * math.sin(0.2 * t), -1 / 15], atol=1e-14
    )
    np.testing.assert_allclose(
        ref.acc_ned_m_s2, [-0.04 * math.cos(0.1 * t), -0.16 * math.cos(0.2 * t), 0.0], atol=1e-14
    )
    np.testing.assert_allclose(
        ref.jerk_ned_m_s3, [0.004 * math.sin(0.1 * t), 0.032 * math.sin(0.2 * t), 0.0], atol=1e-14
    )
    np.testing.assert_allclose(
        ref.snap_ned_m_s4, [0.0004 * math.cos(0.1 * t), 0.0064 * math.cos(0.2 * t), 0.0], atol=1e-14
    )


def test_paper_specific_values():
    ref0 = PaperTrajectory().sample(0.0)
    np.testing.assert_allclose(ref0.pos_ned_m, [4.0, 4.0, -1.0], atol=1e-15)
    ref15 = PaperTrajectory().sample(15.0)
    # 15 s: climbed 1 m (altitude 2 m), x = 4 cos 1.5, y = 4 cos 3
    np.testing.assert_allclose(ref15.pos_ned_m, [0.28294880, -3.95996998, -2.0], atol=1e-8)
    assert PaperTrajectory().duration_s == math.inf


# --- hover, circle, figure eight -----------------------------------------------------------

def test_hover_is_constant():
    traj = HoverTrajectory(CENTER, yaw_rad=1.2)
    assert traj.duration_s == math.inf
    for t in (-3.0, 0.0, 1.7, 1e5):
        ref = traj.sample(t)
        np.testing.assert_array_equal(ref.pos_ned_m, CENTER)
        for f in FIELDS[1:]:
            np.testing.assert_array_equal(getattr(ref, f), np.zeros(3))
        assert ref.yaw_rad == 1.2


def test_circle_geometry_without_ramp():
    r, period = 2.0, 8.0
    traj = CircleTrajectory(CENTER, r, period)
    w = 2 * math.pi / period
    np.testing.assert_allclose(traj.sample(0.0).pos_ned_m, np.add(CENTER, (r, 0, 0)), atol=1e-14)
    quarter, lap, start = traj.sample(period / 4), traj.sample(period), traj.sample(0.0)
    np.testing.assert_allclose(quarter.pos_ned_m, np.add(CENTER, (0, r, 0)), atol=1e-14)
    np.testing.assert_allclose(lap.pos_ned_m, start.pos_ned_m, atol=1e-14)
    for t in np.linspace(0.0, period, 13):
        ref = traj.sample(float(t))
        off = ref.pos_ned_m - CENTER
        assert off[2] == 0.0
        assert np.linalg.norm(off) == pytest.approx(r, rel=1e-14)
        assert np.linalg.norm(ref.vel_ned_m_s) == pytest.approx(r * w, rel=1e-14)
        # centripetal: a = -w^2 (p - c)
        np.testing.assert_allclose(ref.acc_ned_m_s2, -(w**2) * off, atol=1e-14)
        np.testing.assert_allclose(ref.snap_ned_m_s4, w**4 * off, atol=1e-14)


def test_figure_eight_closed_form():
    a, period = 3.0, 6.0
    traj = FigureEightTrajectory(CENTER, a, period)
    w = 2 * math.pi / period
    for t in (0.0, 0.7, 1.5, 4.2):
        th = w * t
        ref = traj.sample(t)
        np.testing.assert_allclose(
            ref.pos_ned_m,
            [CENTER[0] + a * math.sin(th), CENTER[1] + a / 2 * math.sin(2 * th), CENTER[2]],
            atol=1e-14,
        )
        np.testing.assert_allclose(
            ref.snap_ned_m_s4,
            [a * w**4 * math.sin(th), 8 * a * w**4 * math.sin(2 * th), 0.0],
            atol=1e-13,
        )
    np.testing.assert_allclose(traj.sample(period / 2).pos_ned_m, CENTER, atol=1e-14)


@pytest.mark.parametrize("cls", [CircleTrajectory, FigureEightTrajectory])
def test_ramp_starts_at_rest_reaches_full_speed_and_is_smooth(cls):
    ramp, period = 4.0, 10.0
    ramped = cls(CENTER, 2.0, period, ramp_s=ramp)
    plain = cls(CENTER, 2.0, period)
    w = 2 * math.pi / period
    # at rest (and waiting at the start point) before and at t = 0
    for t in (-2.0, 0.0):
        ref = ramped.sample(t)
        at_rest = {f: np.zeros(3) for f in FIELDS[1:]}
        _assert_ref_close(ref, dataclasses.replace(plain.sample(0.0), **at_rest))
    # angular speed rises monotonically from 0 to omega over the ramp
    speeds = [ramped.phase(float(t))[1] for t in np.linspace(0.0, ramp, 101)]
    assert speeds[0] == 0.0 and speeds[-1] == pytest.approx(w, rel=1e-14)
    assert all(b >= a for a, b in zip(speeds, speeds[1:]))
    # after the ramp: the plain curve delayed by ramp / 2
    for t in (ramp, ramp + 0.3, 17.0):
        _assert_ref_close(ramped.sample(t), plain.sample(t - ramp / 2), atol=1e-12)
    # every derivative up to snap is continuous where the ramp starts and ends
    for tb in (0.0, ramp):
        left, right = ramped.sample(tb - 1e-9), ramped.sample(tb + 1e-9)
        for f in FIELDS:
            np.testing.assert_allclose(
                getattr(left, f), getattr(right, f), atol=1e-7, err_msg=f"{f} at {tb}"
            )


def test_phase_curve_rejects_bad_parameters():
    with pytest.raises(ValueError, match="radius_m"):
        CircleTrajectory(CENTER, 0.0, 5.0)
    with pytest.raises(ValueError, match="period_s"):
        FigureEightTrajectory(CENTER, 1.0, -1.0)
    with pytest.raises(ValueError, match="ramp_s"):
        CircleTrajectory(CENTER, 1.0, 5.0, ramp_s=-1.0)
    with pytest.raises(ValueError, match="center_ned_m"):
        HoverTrajectory((0.0, math.nan, 0.0))


# --- waypoints -----------------------------------------------------------------------------

def test_waypoint_segment_times_follow_cruise_speed():
    wp = _waypoints()
    v = 2.0
    expected = [
        10.0 / v * 1.875,  # 9.375
        5.0 / v * 1.875,  # |(0, 4, -3)| = 5 -> 4.6875
        1.0,  # repeated waypoint: the 1 s floor
        1.0,  # 0.5 m -> 0.46875 s, raised to 1 s
    ]
    assert MIN_JERK_PEAK_TO_MEAN_SPEED == 1.875
    np.testing.assert_allclose(wp.segment_times_s, expected, rtol=1e-15)
    assert wp.duration_s == pytest.approx(sum(expected), rel=1e-15)


def test_waypoints_are_passed_at_rest_at_segment_boundaries():
    wp = _waypoints()
    bounds = np.concatenate([[0.0], np.cumsum(wp.segment_times_s)])
    assert len(bounds) == len(wp.points_ned_m)
    for tb, p in zip(bounds, wp.points_ned_m):
        for t in (tb - 1e-9, tb, tb + 1e-9):
            ref = wp.sample(float(t))
            np.testing.assert_allclose(ref.pos_ned_m, p, atol=1e-9)
            np.testing.assert_allclose(ref.vel_ned_m_s, np.zeros(3), atol=1e-9)
            np.testing.assert_allclose(ref.acc_ned_m_s2, np.zeros(3), atol=1e-6)


def test_waypoint_peak_speed_equals_cruise_speed_on_a_long_segment():
    v = 1.5
    wp = WaypointTrajectory([(0.0, 0.0, -1.0), (30.0, 40.0, -1.0)], cruise_speed_m_s=v)
    assert wp.duration_s == pytest.approx(50.0 / v * 1.875)
    times = np.linspace(0.0, wp.duration_s, 2001)
    speeds = [np.linalg.norm(wp.sample(float(t)).vel_ned_m_s) for t in times]
    assert max(speeds) == pytest.approx(v, rel=0.01)
    # midpoint: exactly the peak, heading along the segment
    mid = wp.sample(wp.duration_s / 2)
    assert np.linalg.norm(mid.vel_ned_m_s) == pytest.approx(v, rel=1e-12)
    np.testing.assert_allclose(mid.pos_ned_m, (15.0, 20.0, -1.0), atol=1e-12)
    np.testing.assert_allclose(mid.vel_ned_m_s / v, (0.6, 0.8, 0.0), atol=1e-12)


def test_waypoint_fixed_segment_time():
    pts = [(0, 0, 0), (1, 0, 0), (1, 50, 0)]
    wp = WaypointTrajectory(pts, segment_time_s=2.5, cruise_speed_m_s=0.1)
    assert wp.segment_times_s == (2.5, 2.5)
    assert wp.duration_s == 5.0
    np.testing.assert_allclose(wp.sample(1.25).pos_ned_m, (0.5, 0.0, 0.0), atol=1e-14)


def test_waypoints_hold_the_ends():
    wp = _waypoints()
    first, last = wp.points_ned_m[0], wp.points_ned_m[-1]
    for t in (wp.duration_s, wp.duration_s + 0.01, wp.duration_s + 1e4):
        ref = wp.sample(t)
        np.testing.assert_array_equal(ref.pos_ned_m, last)
        for f in FIELDS[1:]:
            np.testing.assert_array_equal(getattr(ref, f), np.zeros(3))
    for t in (-5.0, 0.0):
        ref = wp.sample(t)
        np.testing.assert_array_equal(ref.pos_ned_m, first)
        np.testing.assert_array_equal(ref.vel_ned_m_s, np.zeros(3))


def test_single_waypoint_is_a_hover():
    p = (3.0, -1.0, -4.0)
    wp = WaypointTrajectory([p], cruise_speed_m_s=1.0, yaw_rad=0.5)
    hover = HoverTrajectory(p, yaw_rad=0.5)
    assert wp.duration_s == 0.0
    for t in (-1.0, 0.0, 0.5, 100.0):
        _assert_ref_close(wp.sample(t), hover.sample(t), atol=0.0)


def test_waypoint_rejects_bad_input():
    with pytest.raises(ValueError, match="waypoints_ned_m: needs at least one waypoint"):
        WaypointTrajectory([])
    with pytest.raises(ValueError, match=re.escape("waypoints_ned_m[1]")):
        WaypointTrajectory([(0, 0, 0), (1, 2)])
    with pytest.raises(ValueError, match="segment_time_s"):
        WaypointTrajectory([(0, 0, 0), (1, 0, 0)], segment_time_s=0.0)
    with pytest.raises(ValueError, match="cruise_speed_m_s"):
        WaypointTrajectory([(0, 0, 0), (1, 0, 0)], cruise_speed_m_s=0.0)


# --- factory -------------------------------------------------------------------------------

@pytest.mark.parametrize(
    "kind, cls",
    [
        ("paper", PaperTrajectory),
        ("hover", HoverTrajectory),
        ("circle", CircleTrajectory),
        ("figure8", FigureEightTrajectory),
        ("waypoints", WaypointTrajectory),
    ],
)
def test_make_trajectory_dispatches_each_type(kind, cls):
    cfg = TrajectoryConfig(
        type=kind,
        center_ned_m=CENTER,
        radius_m=2.5,
        period_s=12.0,
        yaw_deg=90.0,
        ramp_s=2.0,
        waypoints_ned_m=((0.0, 0.0, -1.0), (4.0, 0.0, -1.0)),
        cruise_speed_m_s=2.0,
    )
    traj = make_trajectory(cfg)
    assert isinstance(traj, cls) and isinstance(traj, Trajectory)
    ref = traj.sample(5.0)
    assert ref.yaw_rad == pytest.approx(math.pi / 2, rel=1e-15)
    if kind == "paper":
        _assert_ref_close(ref, PaperTrajectory(math.pi / 2).sample(5.0))
    elif kind == "hover":
        np.testing.assert_array_equal(ref.pos_ned_m, CENTER)
    elif kind in ("circle", "figure8"):
        assert traj.radius_m == 2.5 and traj.period_s == 12.0 and traj.ramp_s == 2.0
        assert traj.center_ned_m == CENTER
        assert math.isinf(traj.duration_s)
    else:
        assert traj.duration_s == pytest.approx(4.0 / 2.0 * 1.875)
        np.testing.assert_array_equal(ref.pos_ned_m, (4.0, 0.0, -1.0))


def test_make_trajectory_uses_segment_time_when_given():
    pts = ((0, 0, 0), (9, 0, 0), (9, 9, 0))
    cfg = TrajectoryConfig(type="waypoints", waypoints_ned_m=pts, segment_time_s=3.0)
    traj = make_trajectory(cfg)
    assert traj.segment_times_s == (3.0, 3.0) and traj.duration_s == 6.0


@pytest.mark.parametrize("kind", ["paper", "circle", "figure8", "waypoints"])
def test_time_offset_shifts_sampling(kind):
    base = TrajectoryConfig(
        type=kind,
        ramp_s=1.0,
        waypoints_ned_m=((0.0, 0.0, -1.0), (4.0, 3.0, -1.0)),
        cruise_speed_m_s=1.0,
    )
    offset = 2.5
    plain = make_trajectory(base)
    shifted = make_trajectory(dataclasses.replace(base, time_offset_s=offset))
    for t in (0.0, 0.4, 1.3, 3.0, 7.7):
        _assert_ref_close(shifted.sample(t), plain.sample(t + offset), atol=0.0)
    if kind == "waypoints":
        assert shifted.duration_s == pytest.approx(plain.duration_s - offset)
    else:
        assert shifted.duration_s == math.inf


def test_zero_offset_is_not_wrapped_and_large_offset_floors_duration():
    pts = ((0, 0, 0), (1, 0, 0))
    cfg = TrajectoryConfig(type="waypoints", waypoints_ned_m=pts, segment_time_s=2.0)
    assert isinstance(make_trajectory(cfg), WaypointTrajectory)
    late = make_trajectory(dataclasses.replace(cfg, time_offset_s=10.0))
    assert late.duration_s == 0.0
    np.testing.assert_array_equal(late.sample(0.0).pos_ned_m, (1.0, 0.0, 0.0))


def test_make_trajectory_empty_waypoints_raises_with_the_key():
    cfg = TrajectoryConfig(type="waypoints", waypoints_ned_m=())
    with pytest.raises(ValueError) as info:
        make_trajectory(cfg)
    assert str(info.value) == "trajectory.waypoints_ned_m: needs at least one waypoint"


def test_make_trajectory_names_the_section_for_constructor_errors():
    cfg = TrajectoryConfig(type="hover", center_ned_m=(0.0, 0.0, math.inf))
    with pytest.raises(ValueError, match=r"^trajectory\.center_ned_m: "):
        make_trajectory(cfg)

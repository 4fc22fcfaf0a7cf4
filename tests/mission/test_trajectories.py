"""Reference trajectories: analytic derivatives, the paper's helix, rest-to-rest
transfers, the start ramp, start-pose placement and the mission-file specs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mission.schema import ConfigError, build
from mission.trajectories import (
    MIN_SNAP_PEAK_SPEED_FACTOR,
    FigureEight,
    Helix,
    MinSnapWaypoint,
    Ramped,
    Relative,
    Waypoint,
    min_snap_transfer_s,
)
from mission.trajectory_specs import (
    FigureEightSpec,
    HelixSpec,
    TrajectorySpec,
    WaypointSpec,
    build_trajectory,
)

PI = math.pi
H = 1e-4  # finite-difference step (s)


def speed(traj, t):
    return np.linalg.norm(traj.evaluate(t).pos_derivs_m[:, 1, :], axis=1)


def assert_derivatives_consistent(traj, t):
    """Each derivative equals the central difference of the one below it."""
    mid, lo, hi = traj.evaluate(t), traj.evaluate(t - H), traj.evaluate(t + H)
    for name, lo_d, mid_d, hi_d, orders in [
        ("position", lo.pos_derivs_m, mid.pos_derivs_m, hi.pos_derivs_m, 5),
        ("yaw", lo.yaw_derivs, mid.yaw_derivs, hi.yaw_derivs, 3),
    ]:
        for k in range(1, orders):
            fd = (hi_d[:, k - 1] - lo_d[:, k - 1]) / (2.0 * H)
            exact = mid_d[:, k]
            scale = max(1.0, float(np.abs(exact).max()))
            assert_allclose(fd, exact, rtol=1e-5, atol=1e-6 * scale, err_msg=f"{name} order {k}")


def sample_times(duration_s, breakpoints=(), seed=0):
    """Times over [0, 1.2 duration] (past the end too), denser up to past the last
    breakpoint (end of a ramp or transfer), and away from the breakpoints."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0.0, 1.2 * duration_s, 300)
    if breakpoints:
        t = np.concatenate([t, rng.uniform(0.0, 1.5 * max(breakpoints), 200)])
    for b in (0.0, *breakpoints):
        t = t[np.abs(t - b) > 10 * H]
    return t


# ----------------------------------------------------------------------------------
# Derivatives of every trajectory


CASES = {
    "waypoint": (Waypoint((6.0, 8.0, 10.0), yaw_rad=0.3), ()),
    "min-snap": (
        MinSnapWaypoint((1.0, -2.0, 0.5), (6.0, 8.0, 10.0), 0.2, -1.0, transfer_s=7.0),
        (7.0,),
    ),
    "helix": (Helix(), ()),
    "helix-custom": (Helix(2.0, 0.7, -0.4, 0.5, yaw_rad=1.0, duration_s=30.0), ()),
    "figure-eight": (FigureEight(3.0, 12.0, altitude_m=2.0, duration_s=40.0, ramp_s=6.0), (6.0,)),
    "figure-eight-unramped": (FigureEight(3.0, 12.0, duration_s=40.0, ramp_s=0.0), ()),
    "ramped-helix": (Ramped(Helix(), ramp_s=8.0), (8.0,)),
    "ramped-min-snap": (Ramped(MinSnapWaypoint((0, 0, 0), (1, 2, 3), 0.0, 1.0, 4.0), 2.0), (2, 5)),
    "relative-ramped-helix": (Relative(Ramped(Helix(), 8.0), (5.0, -3.0, 2.0), 2.0), (8.0,)),
}


@pytest.mark.parametrize("name", CASES)
def test_that_every_derivative_is_the_time_derivative_of_the_one_below(name):
    traj, breakpoints = CASES[name]
    assert_derivatives_consistent(traj, sample_times(traj.duration_s, breakpoints))


@pytest.mark.parametrize("name", CASES)
def test_that_evaluate_on_many_times_equals_evaluating_one_at_a_time(name):
    traj, _ = CASES[name]
    t = np.concatenate([np.linspace(-1.0, 12.0, 27), [50.0, 0.0, 120.0]])
    batch = traj.evaluate(t)
    single = [traj.evaluate(t[i : i + 1]) for i in range(t.size)]
    assert batch.pos_derivs_m.shape == (t.size, 5, 3)
    assert batch.yaw_derivs.shape == (t.size, 3)
    assert_allclose(batch.t_s, t)
    # equal up to rounding (a matrix product sums in a different order for one row)
    tol = {"rtol": 1e-12, "atol": 1e-12}
    assert_allclose(batch.pos_derivs_m, np.concatenate([s.pos_derivs_m for s in single]), **tol)
    assert_allclose(batch.yaw_derivs, np.concatenate([s.yaw_derivs for s in single]), **tol)


@pytest.mark.parametrize("name", CASES)
def test_that_evaluate_accepts_no_times_and_rejects_a_2d_array(name):
    traj, _ = CASES[name]
    assert traj.evaluate(np.zeros(0)).pos_derivs_m.shape == (0, 5, 3)
    with pytest.raises(ValueError, match="shape"):
        traj.evaluate(np.zeros((2, 2)))


# ----------------------------------------------------------------------------------
# Waypoint and helix: the paper's references


def test_that_a_waypoint_is_a_step_to_the_target_held_past_its_duration():
    ref = Waypoint((6.0, 8.0, 10.0), yaw_rad=0.5, duration_s=100.0).evaluate(
        np.array([0.0, 50.0, 250.0])
    )
    assert_allclose(ref.pos_derivs_m[:, 0], [[6.0, 8.0, 10.0]] * 3)
    assert_allclose(ref.pos_derivs_m[:, 1:], 0.0)
    assert_allclose(ref.yaw_derivs, [[0.5, 0.0, 0.0]] * 3)


def test_that_the_helix_is_the_papers_equation_34():
    t = np.array([0.0, 2.5, 5.0, 10.0, 37.3, 150.0])  # 150 s: past the duration, continued
    ref = Helix().evaluate(t)
    wt = PI * t / 10.0
    assert_allclose(
        ref.pos_derivs_m[:, 0],
        np.column_stack([np.sin(wt), -1.0 + np.cos(wt), t + np.sin(wt)]),
        atol=1e-12,
    )
    w = PI / 10.0
    assert_allclose(
        ref.pos_derivs_m[:, 1],
        np.column_stack([w * np.cos(wt), -w * np.sin(wt), 1.0 + w * np.cos(wt)]),
        atol=1e-12,
    )
    assert_allclose(ref.pos_derivs_m[0, 1], [PI / 10.0, 0.0, 1.0 + PI / 10.0], atol=1e-15)
    assert_allclose(ref.pos_derivs_m[2, 2], [-(w**2), 0.0, -(w**2)], atol=1e-15)  # t = 5
    assert_allclose(ref.pos_derivs_m[3, 4], [0.0, -(w**4), 0.0], atol=1e-15)  # t = 10
    assert_allclose(ref.yaw_derivs, 0.0)


def test_that_helix_parameters_scale_the_formula():
    r, w, c, a = 2.0, 0.5, -0.3, 0.25
    t = np.array([1.7])
    pos = Helix(r, w, c, a).evaluate(t).pos_derivs_m[0, 0]
    expected = [r * math.sin(w * 1.7), -r + r * math.cos(w * 1.7), c * 1.7 + a * math.sin(w * 1.7)]
    assert_allclose(pos, expected, atol=1e-14)


# ----------------------------------------------------------------------------------
# Minimum-snap transfer


def test_that_the_min_snap_transfer_starts_and_ends_at_rest_and_holds_the_target():
    start, target, T = (1.0, 2.0, 3.0), (4.0, -2.0, 15.0), 8.0
    traj = MinSnapWaypoint(start, target, yaw_start_rad=0.5, yaw_rad=2.0, transfer_s=T)
    ref = traj.evaluate(np.array([0.0, T, T + 20.0, -1.0]))
    assert_allclose(ref.pos_derivs_m[0, 0], start)
    assert_allclose(ref.pos_derivs_m[1:3, 0], [target, target], atol=1e-12)
    assert_allclose(ref.pos_derivs_m[3, 0], start)
    assert_allclose(ref.pos_derivs_m[:, 1:4], 0.0, atol=1e-12)  # velocity, acc, jerk
    assert_allclose(ref.pos_derivs_m[1:, 4], 0.0)  # snap: zero from T on, and before 0
    assert_allclose(ref.yaw_derivs[:, 0], [0.5, 2.0, 2.0, 0.5], atol=1e-12)
    assert_allclose(ref.yaw_derivs[:, 1:], 0.0, atol=1e-12)
    # the unconstrained snap at the start: 840 d / T^4
    assert_allclose(ref.pos_derivs_m[0, 4], 840.0 * np.subtract(target, start) / T**4)


def test_that_the_min_snap_peak_speed_is_35_16_of_distance_over_time():
    start, target, T = (0.0, 0.0, 0.0), (6.0, 8.0, 10.0), 12.0
    traj = MinSnapWaypoint(start, target, transfer_s=T)
    distance = math.dist(start, target)
    expected = 35.0 / 16.0 * distance / T
    t = np.linspace(0.0, T, 100_001)  # includes T/2, where the peak is
    assert_allclose(speed(traj, t).max(), expected, rtol=1e-12)
    assert_allclose(speed(traj, np.array([T / 2])), [expected], rtol=1e-12)
    assert MIN_SNAP_PEAK_SPEED_FACTOR == 35.0 / 16.0


def test_that_with_peak_speed_chooses_the_transfer_time_for_that_speed():
    traj = MinSnapWaypoint.with_peak_speed((0.0, 0.0, 0.0), (6.0, 8.0, 0.0), 2.0)
    assert traj.transfer_s == pytest.approx(35.0 / 16.0 * 10.0 / 2.0)
    t = np.linspace(0.0, traj.transfer_s, 10_001)
    assert speed(traj, t).max() == pytest.approx(2.0, rel=1e-9)
    assert min_snap_transfer_s(10.0, 2.0) == pytest.approx(traj.transfer_s)


def test_that_with_peak_speed_respects_the_yaw_rate_and_minimum_transfer_time():
    turn = MinSnapWaypoint.with_peak_speed(
        (0, 0, 0), (1, 0, 0), 2.0, yaw_rad=PI, peak_yaw_rate_rad_s=0.5
    )
    assert turn.transfer_s == pytest.approx(35.0 / 16.0 * PI / 0.5)
    t = np.linspace(0.0, turn.transfer_s, 10_001)
    assert np.abs(turn.evaluate(t).yaw_derivs[:, 1]).max() == pytest.approx(0.5, rel=1e-9)
    stay = MinSnapWaypoint.with_peak_speed((1, 1, 1), (1, 1, 1), 2.0, min_transfer_s=3.0)
    assert stay.transfer_s == 3.0
    assert_allclose(stay.evaluate(np.array([0.0, 1.0, 5.0])).pos_derivs_m[:, 0], [[1, 1, 1]] * 3)


def test_that_a_non_positive_transfer_time_is_refused():
    with pytest.raises(ValueError, match="transfer_s"):
        MinSnapWaypoint((0, 0, 0), (1, 0, 0), transfer_s=0.0)


# ----------------------------------------------------------------------------------
# The start ramp (time warp)


def warp_reference(t, T):
    """tau(t) and tau'(t) from the closed forms: tau' = P(s), tau = T W(s), s = t / T."""
    s = np.clip(t / T, 0.0, 1.0)
    tau = T * (7 * s**5 - 14 * s**6 + 10 * s**7 - 2.5 * s**8) + np.maximum(t - T, 0.0)
    return tau, 35 * s**4 - 84 * s**5 + 70 * s**6 - 20 * s**7


def test_that_a_ramped_trajectory_starts_at_rest_at_the_inner_start():
    helix = Helix()
    ref = Ramped(helix, ramp_s=10.0).evaluate(np.array([0.0, -2.0]))
    assert_allclose(ref.pos_derivs_m[:, 0], helix.evaluate(np.zeros(2)).pos_derivs_m[:, 0])
    assert_allclose(ref.pos_derivs_m[:, 1:], 0.0, atol=1e-14)  # velocity to snap
    assert_allclose(ref.yaw_derivs[:, 1:], 0.0, atol=1e-14)


def test_that_the_ramp_follows_the_inner_path_on_the_warped_clock():
    helix, T = Helix(), 10.0
    t = np.linspace(0.0, 14.0, 57)
    tau, tau_dot = warp_reference(t, T)
    ramped, inner = Ramped(helix, T).evaluate(t), helix.evaluate(tau)
    assert_allclose(ramped.pos_derivs_m[:, 0], inner.pos_derivs_m[:, 0], atol=1e-12)
    assert_allclose(
        ramped.pos_derivs_m[:, 1], inner.pos_derivs_m[:, 1] * tau_dot[:, None], atol=1e-12
    )


def test_that_after_the_ramp_it_is_the_inner_trajectory_delayed_by_half_the_ramp():
    helix, T = Helix(), 10.0
    ramped = Ramped(helix, T)
    after = np.linspace(T, 60.0, 41)
    want = helix.evaluate(after - T / 2)
    fast = ramped.evaluate(after)  # every time past the ramp
    general = ramped.evaluate(np.concatenate([[1.0], after]))  # one inside it
    for pos, yaw in [
        (fast.pos_derivs_m, fast.yaw_derivs),
        (general.pos_derivs_m[1:], general.yaw_derivs[1:]),
    ]:
        assert_allclose(pos, want.pos_derivs_m, atol=1e-12)
        assert_allclose(yaw, want.yaw_derivs, atol=1e-12)
    assert ramped.duration_s == helix.duration_s + T / 2


def test_that_the_ramp_never_exceeds_the_inner_speed():
    helix = Helix()
    t = np.linspace(0.0, 20.0, 20_001)
    assert speed(Ramped(helix, 10.0), t).max() <= speed(helix, t).max() + 1e-12


def test_that_a_ramp_must_have_a_positive_length():
    with pytest.raises(ValueError, match="ramp_s"):
        Ramped(Helix(), 0.0)


# ----------------------------------------------------------------------------------
# Figure eight


def test_that_the_figure_eight_is_the_1_2_lissajous_curve_at_its_altitude():
    A, period = 3.0, 20.0
    traj = FigureEight(A, period, altitude_m=1.5, ramp_s=0.0)
    t = np.linspace(0.0, 40.0, 81)
    w = 2 * PI / period
    expected = np.column_stack([A * np.sin(w * t), A / 2 * np.sin(2 * w * t), np.full(t.size, 1.5)])
    assert_allclose(traj.evaluate(t).pos_derivs_m[:, 0], expected, atol=1e-12)
    assert_allclose(traj.evaluate(t).yaw_derivs, 0.0)


@pytest.mark.parametrize("ramp_s", [0.0, 5.0])
def test_that_from_peak_speed_gives_that_peak_speed(ramp_s):
    traj = FigureEight.from_peak_speed(2.5, amplitude_m=4.0, duration_s=60.0, ramp_s=ramp_s)
    # measured on a dense grid over more than a period, past the ramp
    t = np.linspace(0.0, ramp_s + 1.2 * traj.period_s, 400_001)
    assert speed(traj, t).max() == pytest.approx(2.5, rel=1e-3)
    assert traj.peak_speed_m_s == pytest.approx(2.5, rel=1e-12)


def test_that_a_ramped_figure_eight_starts_at_rest_and_then_runs_the_curve():
    ramped = FigureEight(3.0, 15.0, altitude_m=1.0, ramp_s=6.0)
    bare = FigureEight(3.0, 15.0, altitude_m=1.0, ramp_s=0.0)
    start = ramped.evaluate(np.zeros(1))
    assert_allclose(start.pos_derivs_m[0, 0], [0.0, 0.0, 1.0], atol=1e-15)
    assert_allclose(start.pos_derivs_m[0, 1:], 0.0, atol=1e-15)
    t = np.linspace(6.0, 30.0, 25)
    assert_allclose(
        ramped.evaluate(t).pos_derivs_m, bare.evaluate(t - 3.0).pos_derivs_m, atol=1e-12
    )


# ----------------------------------------------------------------------------------
# Relative to a start pose


def test_that_relative_rotates_by_the_start_yaw_and_adds_the_origin():
    helix = Helix()
    t = np.array([0.0, 3.0, 12.0])
    inner = helix.evaluate(t).pos_derivs_m
    ref = Relative(helix, origin_m=(10.0, 20.0, 30.0), yaw_rad=PI / 2).evaluate(t)
    # a 90 deg turn about z maps (x, y, z) to (-y, x, z), for every derivative
    rotated = np.stack([-inner[..., 1], inner[..., 0], inner[..., 2]], axis=-1)
    assert_allclose(ref.pos_derivs_m[:, 1:], rotated[:, 1:], atol=1e-14)
    assert_allclose(ref.pos_derivs_m[:, 0], rotated[:, 0] + [10.0, 20.0, 30.0], atol=1e-12)
    assert_allclose(ref.pos_derivs_m[0, 1], [0.0, PI / 10, 1 + PI / 10], atol=1e-15)
    assert_allclose(ref.yaw_derivs, [[PI / 2, 0.0, 0.0]] * 3)
    assert_allclose(ref.t_s, t)


def test_that_a_relative_waypoint_ahead_ends_ahead_of_the_vehicle():
    ahead = MinSnapWaypoint((0, 0, 0), (1.0, 0.0, 0.0), yaw_rad=0.25, transfer_s=2.0)
    ref = Relative(ahead, (5.0, 5.0, 1.0), yaw_rad=PI / 2).evaluate(np.array([3.0]))
    assert_allclose(ref.pos_derivs_m[0, 0], [5.0, 6.0, 1.0], atol=1e-12)  # facing +y
    assert ref.yaw_derivs[0, 0] == pytest.approx(PI / 2 + 0.25)
    assert Relative(ahead, (0, 0, 0)).duration_s == ahead.duration_s


# ----------------------------------------------------------------------------------
# Mission-file specs


def test_that_build_picks_the_spec_by_its_kind():
    assert isinstance(
        build(TrajectorySpec, {"kind": "waypoint", "target_m": [6, 8, 10]}), WaypointSpec
    )
    assert isinstance(build(TrajectorySpec, {"kind": "helix"}), HelixSpec)
    spec = build(TrajectorySpec, {"kind": "figure-eight", "amplitude_m": 2, "peak_speed_m_s": 1})
    assert isinstance(spec, FigureEightSpec)
    assert spec.ramp_s == 5.0


def test_that_the_papers_waypoint_spec_builds_the_step():
    spec = build(TrajectorySpec, {"kind": "waypoint", "target_m": [6, 8, 10], "yaw_deg": 90})
    traj = build_trajectory(spec, duration_s=100.0)
    assert isinstance(traj, Waypoint)
    assert traj.duration_s == 100.0
    ref = traj.evaluate(np.array([0.0]))
    assert_allclose(ref.pos_derivs_m[0, 0], [6.0, 8.0, 10.0])
    assert ref.yaw_derivs[0, 0] == pytest.approx(PI / 2)


@pytest.mark.parametrize(
    ("extra", "transfer_s"),
    [({"transfer_s": 12.0}, 12.0), ({"peak_speed_m_s": 2.0}, 35 / 16 * math.sqrt(200) / 2)],
)
def test_that_a_smooth_waypoint_spec_builds_the_min_snap_transfer(extra, transfer_s):
    data = {"kind": "waypoint", "target_m": [6, 8, 10], "smooth": True, **extra}
    traj = build_trajectory(build(TrajectorySpec, data), duration_s=60.0)
    assert isinstance(traj, MinSnapWaypoint)
    assert traj.transfer_s == pytest.approx(transfer_s)
    assert traj.start_m == (0.0, 0.0, 0.0)
    assert_allclose(traj.evaluate(np.array([transfer_s])).pos_derivs_m[0, 0], [6, 8, 10])


def test_that_the_helix_spec_builds_the_paper_helix_and_the_ramped_one():
    plain = build_trajectory(build(TrajectorySpec, {"kind": "helix"}), duration_s=100.0)
    assert plain == Helix(duration_s=100.0)
    spec = build(TrajectorySpec, {"kind": "helix", "ramp_s": 10, "radius_m": 2})
    ramped = build_trajectory(spec, duration_s=100.0)
    assert isinstance(ramped, Ramped)
    assert ramped.duration_s == pytest.approx(100.0)
    assert ramped.inner == Helix(radius_m=2.0, duration_s=95.0)


def test_that_the_figure_eight_spec_builds_the_curve_with_its_peak_speed():
    spec = build(
        TrajectorySpec,
        {"kind": "figure-eight", "amplitude_m": 3, "peak_speed_m_s": 1.5, "altitude_m": 2},
    )
    traj = build_trajectory(spec, duration_s=45.0)
    assert isinstance(traj, FigureEight)
    assert (traj.amplitude_m, traj.altitude_m, traj.ramp_s, traj.duration_s) == (3, 2, 5, 45)
    assert traj.peak_speed_m_s == pytest.approx(1.5)


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"kind": "helix", "radius_m": -1.0}, "trajectory.radius_m"),
        ({"kind": "helix", "angular_rate_rad_s": 0}, "trajectory.angular_rate_rad_s"),
        ({"kind": "helix", "ramp_s": -2}, "trajectory.ramp_s"),
        ({"kind": "helix", "radius": 1.0}, "trajectory.radius"),  # a typo is not ignored
        ({"kind": "figure-eight", "amplitude_m": 2}, "trajectory.peak_speed_m_s"),
        ({"kind": "figure-eight", "amplitude_m": 0, "peak_speed_m_s": 1}, "trajectory.amplitude_m"),
        ({"kind": "waypoint", "target_m": [1, 2]}, "trajectory.target_m"),
        ({"kind": "waypoint", "target_m": [1, 2, 3], "transfer_s": 5}, "trajectory.transfer_s"),
        ({"kind": "waypoint", "target_m": [1, 2, 3], "smooth": True}, "trajectory.transfer_s"),
        (
            {"kind": "waypoint", "target_m": [1, 2, 3], "smooth": True, "transfer_s": -1},
            "trajectory.transfer_s",
        ),
        (
            {
                "kind": "waypoint",
                "target_m": [0, 0, 1],
                "smooth": True,
                "transfer_s": 2,
                "peak_speed_m_s": 1,
            },
            "trajectory.peak_speed_m_s",
        ),
        ({"kind": "spiral"}, "trajectory.kind"),
        ({"radius_m": 1.0}, "trajectory.kind"),
    ],
)
def test_that_a_bad_spec_raises_a_config_error_naming_the_key(data, key):
    with pytest.raises(ConfigError) as err:
        build(TrajectorySpec, data, key="trajectory", source="mission.yaml")
    assert err.value.key == key
    assert str(err.value).startswith(f"mission.yaml: {key}:")


def test_that_a_spec_built_on_its_own_also_names_the_key():
    with pytest.raises(ConfigError) as err:
        build(HelixSpec, {"kind": "helix", "radius_m": -1.0}, key="trajectory")
    assert err.value.key == "trajectory.radius_m"


@pytest.mark.parametrize(
    ("data", "key"),
    [
        (
            {"kind": "waypoint", "target_m": [0, 0, 5], "smooth": True, "transfer_s": 30},
            "transfer_s",
        ),
        (
            {"kind": "waypoint", "target_m": [0, 0, 50], "smooth": True, "peak_speed_m_s": 1},
            "peak_speed_m_s",
        ),
        ({"kind": "helix", "ramp_s": 40}, "ramp_s"),
    ],
)
def test_that_a_spec_that_does_not_fit_the_mission_duration_is_refused(data, key):
    with pytest.raises(ConfigError) as err:
        build_trajectory(build(TrajectorySpec, data), duration_s=20.0)
    assert err.value.key == key

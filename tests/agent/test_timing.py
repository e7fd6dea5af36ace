"""Trajectory timing against analytic speed profiles."""

from __future__ import annotations

import numpy as np
import pytest

from agent.planning import Path
from agent.timing import TimingConfig, TrajectoryTimer, path_from_config
from contract.config.fleet import load_fleet
from contract.config.loader import ConfigError, Section, resolve

TS, H = 0.2, 20


def run(timer: TrajectoryTimer, steps: int, **errors) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    sigma, speed, refs = [], [], []
    for _ in range(steps):
        refs.append(timer.step(**errors))
        sigma.append(timer.sigma_m)
        speed.append(timer.speed_m_s)
    return np.array(sigma), np.array(speed), refs


def test_straight_path_follows_the_trapezoid_profile_and_stops_exactly_at_the_end():
    cfg = TimingConfig(v_max_m_s=0.25, a_max_m_s2=0.05)
    timer = TrajectoryTimer(np.zeros(2), TS, H, cfg, path=np.array([[0.0, 0.0], [5.0, 0.0]]))
    sigma, speed, refs = run(timer, 400)
    assert np.all(speed <= cfg.v_max_m_s + 1e-12)
    assert np.all(np.abs(np.diff(np.concatenate([[0.0], speed]))) <= cfg.a_max_m_s2 * TS + 1e-12)
    assert np.all(np.diff(sigma) >= 0.0)
    assert timer.done and sigma[-1] == pytest.approx(5.0)
    assert np.allclose(refs[-1], [5.0, 0.0])
    # time to the end: L / v + v / a for a trapezoid (continuous time), within two periods
    t_end = (np.argmax(sigma >= 5.0 - 1e-9) + 1) * TS
    assert t_end == pytest.approx(5.0 / 0.25 + 0.25 / 0.05, abs=2 * TS)


def test_speed_at_a_right_angle_corner_is_at_most_the_corner_speed():
    cfg = TimingConfig(v_max_m_s=0.25, a_max_m_s2=0.05, v_corner_m_s=0.05)
    timer = TrajectoryTimer(np.zeros(2), TS, H, cfg, path=np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0]]))
    sigma, speed, _ = run(timer, 300)
    k = int(np.argmax(sigma >= 3.0))  # first step at or past the corner
    assert speed[k] <= cfg.v_corner_m_s + cfg.a_max_m_s2 * TS + 1e-12
    assert speed.max() == pytest.approx(cfg.v_max_m_s)  # full speed on both long legs
    # a gentle bend (10 degrees) barely slows it: v_c = v_corner + (v_max - v_corner) cos(10 deg)
    bend = np.array([[0.0, 0.0], [3.0, 0.0], [3.0 + 3 * np.cos(0.1745), 3 * np.sin(0.1745)]])
    timer = TrajectoryTimer(np.zeros(2), TS, H, cfg, path=bend)
    sigma, speed, _ = run(timer, 300)
    k = int(np.argmax(sigma >= 3.0))
    assert speed[k] >= 0.05 + 0.2 * np.cos(0.1745) - cfg.a_max_m_s2 * TS - 1e-9


def test_a_turn_split_into_two_vertices_is_one_corner_only_when_clustered():
    # Two vertices 0.2 m apart turning by 40 degrees each (an octagon's split corner). Per vertex
    # (corner_cluster_m = 0) each is taken at v_c(40 deg); clustered, at v_c(80 deg),
    # with v_c(theta) = v_corner + (v_max - v_corner) cos(theta).
    t = np.radians(40.0)
    pts = np.array([[0.0, 0.0], [3.0, 0.0], [3.0 + 0.2 * np.cos(t), 0.2 * np.sin(t)]])
    pts = np.vstack([pts, pts[-1] + 3.0 * np.array([np.cos(2 * t), np.sin(2 * t)])])
    first = Path(pts).cumulative_m[1]
    for cluster_m, theta in ((0.0, t), (0.5, 2 * t)):
        cfg = TimingConfig(v_max_m_s=0.4, a_max_m_s2=0.1, v_corner_m_s=0.05, corner_cluster_m=cluster_m,
                           corner_reserve_m=0.0)  # the vertices themselves (sharp), not rounded
        timer = TrajectoryTimer(np.zeros(2), TS, H, cfg, path=pts)
        sigma, speed, _ = run(timer, 200)
        v_c = 0.05 + 0.35 * np.cos(theta)
        k = int(np.argmax(sigma >= first))  # first step at or past the first vertex
        assert speed[k] <= v_c + cfg.a_max_m_s2 * TS + 1e-12
        assert speed[k] >= v_c - cfg.a_max_m_s2 * TS - 1e-9  # and no slower than its own rule asks


def test_the_safe_reference_is_every_built_in_fleets_and_its_options_are_checked(tmp_path):
    for name in ("five_transport", "five_maze", "four_hardware"):  # every built-in navigation fleet
        on = load_fleet(resolve(name, "fleets")).navigation.timing
        assert (on.replan_lead_in, on.corner_cluster_m, on.corner_reserve_m) == (True, 0.5, 0.03), name
    assert (TimingConfig().replan_lead_in, TimingConfig().corner_cluster_m) == (True, 0.5)
    for key, value, message in (("replan_lead_in", 1, "true or false"), ("corner_cluster_m", -0.1, ">= 0"),
                                ("corner_cluster_m", 20.0, r"\[0, 10\]"),
                                ("corner_reserve_m", 0.06, "more than half of margin_m")):
        path = tmp_path / f"{key}.yaml"
        path.write_text(f"extends: five_maze\nnavigation:\n  timing:\n    {key}: {value}\n")
        with pytest.raises(ConfigError, match=rf"navigation\.timing\.{key}.*{message}") as err:
            load_fleet(path)
        assert err.value.file == str(path)
    with pytest.raises(ValueError, match="corner_cluster_m"):
        TimingConfig(corner_cluster_m=-1.0)


@pytest.mark.parametrize(
    "errors, factor",
    [
        ({"formation_error_m": 0.05}, 0.5),  # e_f = e_f0
        ({"tracking_error_m": 0.45}, 0.25),  # e_t = 3 e_t0
        ({"formation_error_m": 0.05, "tracking_error_m": 0.15}, 1 / 3),
        ({"formation_error_m": 10.0}, 0.1),  # floored at min_fraction
    ],
)
def test_predicted_errors_slow_the_reference_to_the_analytic_fraction(errors, factor):
    cfg = TimingConfig(v_max_m_s=0.25, a_max_m_s2=0.05)
    timer = TrajectoryTimer(np.zeros(2), TS, H, cfg, path=np.array([[0.0, 0.0], [100.0, 0.0]]))
    _, speed, _ = run(timer, 100, **errors)
    assert speed[-1] == pytest.approx(0.25 * factor, rel=1e-9)


def test_a_changing_formation_slows_the_reference_and_keeps_outer_robots_within_the_speed_limit():
    cfg = TimingConfig(v_max_m_s=0.25, a_max_m_s2=0.05, scale_rate_per_s=0.05)
    rho = 1.0
    line = np.array([[0.0, 0.0], [100.0, 0.0]])
    timer = TrajectoryTimer(np.zeros(2), TS, H, cfg, formation_radius_m=rho, path=line)
    w = 0.05
    _, speed, _ = run(timer, 100, scale_rate_per_s=-w)
    expected = (0.25 - w * rho) * 0.5
    assert speed[-1] == pytest.approx(expected, rel=1e-9)
    assert speed[-1] + w * rho <= 0.25


def test_predictions_with_constant_inputs_are_what_the_following_steps_deliver():
    timer = TrajectoryTimer(np.zeros(2), TS, H, path=np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]]))
    first = timer.step(formation_error_m=0.01)
    later = [timer.step(formation_error_m=0.01)[0] for _ in range(H)]
    assert first.shape == (H + 1, 2)
    assert np.allclose(first[1:], np.array(later), atol=1e-12)


def test_per_step_errors_slow_the_reference_where_they_are_predicted():
    timer_a = TrajectoryTimer(np.zeros(2), TS, H, path=np.array([[0.0, 0.0], [100.0, 0.0]]))
    timer_b = TrajectoryTimer(np.zeros(2), TS, H, path=np.array([[0.0, 0.0], [100.0, 0.0]]))
    run(timer_a, 50)
    run(timer_b, 50)
    late = np.zeros(H + 1)
    late[10:] = 0.5
    ref_a = timer_a.step()
    ref_b = timer_b.step(tracking_error_m=late)
    assert np.allclose(ref_a[:11], ref_b[:11])
    assert ref_b[-1, 0] < ref_a[-1, 0]


def test_a_new_path_continues_from_the_projection_of_the_reference():
    timer = TrajectoryTimer(np.zeros(2), TS, H, path=np.array([[0.0, 0.0], [4.0, 0.0]]))
    run(timer, 50)
    here = timer.position_m.copy()
    v = timer.speed_m_s
    timer.set_path(np.array([[here[0] - 1.0, 0.5], [here[0] + 3.0, 0.5]]))
    assert np.allclose(timer.position_m, [here[0], 0.5])
    assert timer.speed_m_s == v


def test_without_a_path_the_reference_holds_the_start():
    timer = TrajectoryTimer(np.array([1.0, 2.0]), TS, H)
    assert np.allclose(timer.step(), [1.0, 2.0])
    assert timer.done


def test_a_priori_path_from_configuration_and_its_errors():
    s = Section({"path": [[0, 0], [2, 0], [2.0, 3]]}, "fleet.yaml", "reference")
    pts = path_from_config(s)
    assert pts.shape == (3, 2)
    assert Path(pts).length_m == pytest.approx(5.0)
    with pytest.raises(ConfigError, match=r"reference\.path.*at least 2"):
        path_from_config(Section({"path": [[0, 0]]}, "fleet.yaml", "reference"))
    with pytest.raises(ConfigError, match=r"reference\.path.*point 1"):
        path_from_config(Section({"path": [[0, 0], [1, "a"]]}, "fleet.yaml", "reference"))
    with pytest.raises(ConfigError, match="consecutive"):
        path_from_config(Section({"path": [[0, 0], [0, 0]]}, "fleet.yaml", "reference"))


def test_shapes_are_checked_where_data_enters():
    timer = TrajectoryTimer(np.zeros(2), TS, H, path=np.array([[0.0, 0.0], [1.0, 0.0]]))
    with pytest.raises(ValueError, match="formation_error_m"):
        timer.step(formation_error_m=np.zeros(H))
    with pytest.raises(ValueError, match="tracking_error_m"):
        timer.step(tracking_error_m=-1.0)
    with pytest.raises(ValueError, match="start_m"):
        TrajectoryTimer(np.zeros(3), TS, H)
    with pytest.raises(ValueError, match="v_corner_m_s"):
        TimingConfig(v_corner_m_s=1.0)


def test_the_reference_never_passes_the_stop_point_and_brakes_within_the_acceleration_bound():
    cfg = TimingConfig(v_max_m_s=0.25, a_max_m_s2=0.05)
    timer = TrajectoryTimer(np.zeros(2), TS, H, cfg, path=np.array([[0.0, 0.0], [10.0, 0.0]]))
    sigma, speed, refs = [], [], []
    for _ in range(300):
        refs.append(timer.step(stop_at_m=3.0))
        sigma.append(timer.sigma_m)
        speed.append(timer.speed_m_s)
    assert max(sigma) <= 3.0 + 1e-12 and sigma[-1] == pytest.approx(3.0)
    assert np.all(np.array(refs)[:, :, 0] <= 3.0 + 1e-12)  # nor does any predicted point
    assert np.all(np.abs(np.diff(np.concatenate([[0.0], speed]))) <= cfg.a_max_m_s2 * TS + 1e-12)
    # the stop point moves on (the formation has shrunk): the reference continues
    for _ in range(400):
        timer.step(stop_at_m=10.0)
    assert timer.done and timer.sigma_m == pytest.approx(10.0)


def test_remaining_path_starts_at_the_reference_and_keeps_the_corners_ahead():
    sharp = TimingConfig(corner_reserve_m=0.0)  # the path's own vertices
    timer = TrajectoryTimer(np.zeros(2), TS, H, sharp, path=np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]]))
    run(timer, 30)
    rest = timer.remaining_path()
    assert np.allclose(rest.points_m[0], timer.position_m)
    assert np.allclose(rest.points_m[-2:], [[2.0, 0.0], [2.0, 2.0]])
    assert rest.length_m == pytest.approx(4.0 - timer.sigma_m)

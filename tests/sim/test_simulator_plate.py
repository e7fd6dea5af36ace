"""The simulator with and without the plate: exactness, rest, events, sensors, every scenario."""

from dataclasses import replace

import numpy as np
import pytest

from contract.config.loader import builtin_names
from contract.config.scenario import load_scenario
from contract.config.world import Obstacle, ScannerConfig, SensorsConfig, WorldConfig
from contract.messages import Command, CommandMode
from contract.model import RobotModel
from sim.simulator import PlateEvent, Simulator


def velocity_commands(v: np.ndarray, k: int = 0) -> list[Command]:
    return [Command(i, k, CommandMode.VELOCITY, np.zeros(2), v[i]) for i in range(len(v))]


def force_commands(u: np.ndarray, k: int = 0) -> list[Command]:
    return [Command(i, k, CommandMode.FORCE, u[i], np.zeros(2)) for i in range(len(u))]


def test_robots_only_force_step_is_the_exact_zero_order_hold_of_model_1():
    sc = load_scenario("formation_acquisition")
    sim = Simulator(sc.fleet, sc.start_m)
    rng = np.random.default_rng(0)
    a, b = RobotModel(sc.fleet.robot.mass_kg, sc.fleet.robot.damping_ns_per_m).discrete(sim.ts_s)
    x = np.hstack([sc.start_m, np.zeros((4, 2))])
    for k in range(5):
        u = rng.normal(size=(4, 2)) * 5
        sim.advance(force_commands(u, k))
        x = x @ a.T + u @ b.T
    assert np.allclose(sim.x, x, rtol=0, atol=1e-12)


def test_robot_leaving_the_footprint_drops_the_plate_and_then_moves_as_without_it():
    # once the plate is dropped, robots move exactly as without a plate
    sc = load_scenario("plate_hold")
    sim = Simulator.from_scenario(sc)
    u = np.zeros((5, 2))
    u[0] = [-30.0, 0.0]  # r1 pulls out from under the plate's left edge, beyond friction (10 N)
    dropped = []
    for k in range(10):
        rec = sim.advance(force_commands(u, k))
        dropped += [e for e in rec.events if isinstance(e, PlateEvent) and e.kind == "dropped"]
    assert len(dropped) == 1 and dropped[0].robot == 0 and "footprint" in dropped[0].detail
    state = sim.plate_state
    assert state.dropped and np.all(state.normal_force_n == 0.0) and not state.active.any()
    assert np.abs(state.contacts_m[0, 0]) > 1.0  # r1 left the footprint (half length 1.0 m)
    x0 = sim.x.copy()
    a, b = sim.model.discrete(sim.ts_s)
    sim.advance(force_commands(u))
    assert np.allclose(sim.x, x0 @ a.T + u @ b.T, rtol=0, atol=1e-9)


def test_plate_and_robots_moving_together_without_input_come_to_rest_losing_energy():
    sc = load_scenario("plate_hold")
    sim = Simulator.from_scenario(sc)
    v0 = np.array([0.3, -0.1])
    sim.set_velocities(np.tile(v0, (5, 1)), np.r_[v0, 0.0])
    m_r, m_p = sim.model.mass_kg, sim.plate.mass_kg
    energies = []
    for k in range(round(25.0 / sim.ts_s)):
        rec = sim.advance(force_commands(np.zeros((5, 2)), k))
        plate_v = rec.plate.velocity[-1, :2]
        energies.append(0.5 * m_r * np.sum(sim.velocities**2) + 0.5 * m_p * np.sum(plate_v**2))
    assert np.all(np.diff(energies) <= 1e-12)
    assert np.abs(sim.velocities).max() < 1e-3 * np.abs(v0).max()
    assert np.abs(sim.plate_state.velocity).max() < 1e-3 * np.abs(v0).max()
    assert sim.plate_state.slip_distance_m.max() < 1e-3  # no slip to speak of
    assert not sim.plate_state.dropped


def test_a_support_beyond_the_others_lifts_off_and_touches_down_when_it_moves_back():
    sc = load_scenario("plate_hold")
    start = sc.start_m.copy()
    start[4] = [1.0 - 0.97, 1.0]  # r5 under the plate's left overhang
    sim = Simulator(sc.fleet, start, plate=sc.plate, physics=sc.physics)
    assert [(e.kind, e.robot) for e in sim.initial_events] == [("lift_off", 4)]
    assert sim.plate_state.normal_force_n[4] == 0.0
    v = np.zeros((5, 2))
    v[4] = [0.1, 0.0]
    events = []
    for k in range(15):
        events += [e for e in sim.advance(velocity_commands(v, k)).events if isinstance(e, PlateEvent)]
    assert [(e.kind, e.robot) for e in events] == [("touch_down", 4)]
    x_touch = events[0].t_s
    assert 0.0 < x_touch < 3.0
    assert sim.plate_state.normal_force_n[4] > 0.0


def test_normal_forces_sum_to_the_weight_at_every_physics_step():
    sc = load_scenario("plate_hold")
    sim = Simulator.from_scenario(sc)
    for k in range(10):
        rec = sim.advance(velocity_commands(np.tile([0.2, 0.1], (5, 1)), k))
        total = rec.plate.normal_force_n.sum(axis=1)
        assert total == pytest.approx(np.full(sim.n_phys_ts, sim.plate.weight_n))
        assert rec.plate.t_s[-1] == pytest.approx(sim.t_s)


def test_scan_belongs_to_the_state_after_the_step():
    sc = load_scenario("formation_acquisition")
    wall = Obstacle("wall", np.array([[1.5, -5.0], [1.6, -5.0], [1.6, 10.0], [1.5, 10.0]]))
    sensors = SensorsConfig(scanner=ScannerConfig(robots=("r1",), fov_deg=10, beams=3, noise_std_m=0.0))
    sim = Simulator(sc.fleet, sc.start_m, world=WorldConfig((wall,)), sensors=sensors)
    sim.advance(velocity_commands(np.tile([0.4, 0.0], (4, 1))))
    assert sim.scan(0)[1] == pytest.approx(1.5 - sim.positions[0, 0], rel=1e-12)
    with pytest.raises(ValueError, match="carries no scanner"):
        sim.scan(1)


def test_robot_robot_collisions_are_counted_not_resolved():
    sc = load_scenario("formation_acquisition")
    start = np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 5.0], [5.0, 6.0]])
    sim = Simulator(sc.fleet, start)
    v = np.array([[0.4, 0.0], [-0.4, 0.0], [0.0, 0.0], [0.0, 0.0]])
    for k in range(30):
        sim.advance(velocity_commands(v, k))
    assert sim.collisions.robot_robot == 1
    assert sim.positions[0, 0] > sim.positions[1, 0]  # they drove through each other


@pytest.mark.parametrize("name", builtin_names("scenarios"))
def test_every_builtin_scenario_runs_without_nan(name):
    sc = load_scenario(name)
    sim = Simulator.from_scenario(sc)
    goal = sc.reference.com_m + sc.fleet.offsets_m
    vmax = 0.5 * sc.fleet.robot.v_max_m_s
    for k in range(round(min(sc.duration_s, 20.0) / sim.ts_s)):
        v = np.clip(0.5 * (goal - sim.positions), -vmax, vmax)
        rec = sim.advance(velocity_commands(v, k))
        assert np.all(np.isfinite(sim.x))
        if rec.plate is not None:
            for name_, arr in vars(rec.plate).items():
                assert np.all(np.isfinite(arr)), name_
    if sim.plate is not None:
        assert not sim.plate_state.dropped


def test_plate_hold_delivers_the_plate_near_the_setpoint():
    sc = load_scenario("plate_hold")
    sim = Simulator.from_scenario(sc)
    goal = sc.reference.com_m + sc.fleet.offsets_m
    for k in range(round(sc.duration_s / sim.ts_s)):
        sim.advance(velocity_commands(np.clip(0.5 * (goal - sim.positions), -0.25, 0.25), k))
    assert np.linalg.norm(sim.plate_state.pose[:2] - sc.reference.com_m) < 0.02
    assert sim.plate_state.slip_distance_m.max() < 0.01


def test_physics_step_must_divide_the_velocity_loop_period():
    sc = load_scenario("plate_hold")
    with pytest.raises(ValueError, match="physics.dt_s"):
        Simulator(sc.fleet, sc.start_m, plate=sc.plate, physics=replace(sc.physics, dt_s=0.003))


def test_eliminated_velocity_step_equals_the_full_linear_system():
    # Second method: assemble (M/dt + D + S' J S) dv = u - D v - S' F for all 2N + 3 unknowns.
    from sim.friction import friction_force_and_jacobian
    from sim.simulator import implicit_velocity_step

    rng = np.random.default_rng(5)
    n, m_r, d, m_p, i_p, dt, g1, g2 = 5, 20.0, 10.0, 15.0, 7.1, 0.002, 0.5, 100.0
    v = rng.normal(size=(n, 2)) * 0.1
    pv = rng.normal(size=3) * 0.1
    r = rng.uniform(-0.9, 0.9, (n, 2))
    fn = rng.uniform(5, 60, n)
    u = rng.normal(size=(n, 2)) * 5
    s = np.zeros((2 * n, 2 * n + 3))
    s[:, : 2 * n] = np.eye(2 * n)
    s[0::2, 2 * n], s[1::2, 2 * n + 1] = -1.0, -1.0
    s[0::2, 2 * n + 2], s[1::2, 2 * n + 2] = r[:, 1], -r[:, 0]
    vel = np.r_[v.ravel(), pv]
    f, jac = friction_force_and_jacobian((s @ vel).reshape(n, 2), fn, g1, g2)
    jbd = np.zeros((2 * n, 2 * n))
    for i in range(n):
        jbd[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = jac[i]
    mass = np.diag(np.r_[np.full(2 * n, m_r / dt + d), m_p / dt, m_p / dt, i_p / dt])
    rhs = -(s.T @ f.ravel())
    rhs[: 2 * n] += (u - d * v).ravel()
    new = vel + np.linalg.solve(mass + s.T @ jbd @ s, rhs)
    v_new, pv_new, slip = implicit_velocity_step(
        v.tolist(), pv.tolist(), r.tolist(), fn.tolist(), u.tolist(),
        m_r / dt + d, d, (m_p / dt, i_p / dt), g1, g2,
    )
    assert np.allclose(np.array(v_new).ravel(), new[: 2 * n], rtol=1e-10, atol=1e-13)
    assert np.allclose(pv_new, new[2 * n :], rtol=1e-10, atol=1e-13)
    assert np.allclose(np.array(slip).ravel(), s @ new, rtol=1e-10, atol=1e-13)


def test_centre_of_mass_leaving_the_support_polygon_drops_the_plate():
    sc = load_scenario("plate_hold")
    plate = replace(sc.plate, size_m=(4.0, 1.3))  # long plate: the COM leaves before the edge comes
    sim = Simulator(sc.fleet, sc.start_m, plate=plate, physics=sc.physics)
    u = np.tile([200.0, 0.0], (5, 1))  # 10 m/s^2 > gamma1 g: all robots slide right under the plate
    events = []
    for k in range(15):
        rec = sim.advance(force_commands(u, k))
        events += [e for e in rec.events if isinstance(e, PlateEvent)]
        if sim.plate_state.dropped:
            break
    drops = [e for e in events if e.kind == "dropped"]
    assert len(drops) == 1 and drops[0].detail == "centre of mass outside the support polygon"
    last_held = rec.plate.contacts_m[np.argmax(rec.plate.dropped) - 1]
    assert np.all(np.abs(last_held[[0, 1], 0]) < 0.02)  # the hull's left side is at the COM
    assert np.all(np.abs(last_held[:, 0]) < 2.0)  # every contact still on the plate


def test_plate_stats_summarise_the_run():
    from sim.simulator import PlateStats

    sc = load_scenario("plate_hold")
    sim = Simulator.from_scenario(sc)
    stats = PlateStats()
    goal = sc.reference.com_m + sc.fleet.offsets_m
    for k in range(round(sc.duration_s / sim.ts_s)):
        v = np.clip(0.5 * (goal - sim.positions), -0.25, 0.25)
        stats.update(sim.advance(velocity_commands(v, k)).plate)
    s = stats.summary(sc.reference.com_m)
    assert s["delivered"] and not s["dropped"] and s["goal_error_m"] < 0.02
    assert s["min_active_contacts"] == 5
    assert s["max_normal_force_n"] == pytest.approx(sim.plate_state.normal_force_n.max(), rel=0.05)
    assert s["max_slip_m"] == pytest.approx(sim.plate_state.slip_distance_m.max())


def test_formation_turning_in_place_turns_the_plate_with_it():
    sc = load_scenario("plate_hold")
    sim = Simulator.from_scenario(sc)
    centre = sc.plate.pose[0:2]
    omega = 0.15  # [rad/s], counter-clockwise
    for k in range(round(4.0 / sim.ts_s)):
        r = sim.positions - centre
        sim.advance(velocity_commands(omega * np.column_stack([-r[:, 1], r[:, 0]]), k))
    r1 = sim.positions[0] - centre
    turned = np.arctan2(r1[1], r1[0]) - np.arctan2(0.5, -0.8)
    state = sim.plate_state
    assert turned > 0.4  # about omega * 4 s, less the velocity loop's lag
    assert state.pose[2] == pytest.approx(turned, rel=0.02)
    assert np.abs(state.contacts_m - (sc.start_m - centre)).max() < 0.01  # contacts stay put

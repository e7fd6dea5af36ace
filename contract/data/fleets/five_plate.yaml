# Five Robotinos: four at the corners of a 1.6 m x 1.0 m rectangle and one in the middle (paper Section 4.2).
fleet: five
robot:
  mass_kg: 20.0            # Robotino 3 with beam, about 20 kg
  damping_ns_per_m: 10.0   # rolling and motor losses; 2 s velocity time constant
  diameter_m: 0.37         # footprint d (paper, Figure 7)
  u_max_n: 10.0            # 0.5 m/s^2 at 20 kg, near the firmware's 0.4 m/s^2
  du_max_n: 2.0            # per T_s; low jerk so a carried plate does not slip
  v_max_m_s: 0.5           # well inside the firmware's 0.8 m/s
  drive_watchdog_s: 0.2    # restapid stops the drive 200 ms after the last command
robots:                    # counter-clockwise from the top left, as in the paper's Figure 6
  - {id: r1, marker: 1, offset: [-0.8, 0.5]}
  - {id: r2, marker: 2, offset: [-0.8, -0.5]}
  - {id: r3, marker: 3, offset: [0.8, -0.5]}
  - {id: r4, marker: 4, offset: [0.8, 0.5]}
  - {id: r5, marker: 5, offset: [0.0, 0.0]}
controller:
  ts_s: 0.2                # the paper's hardware sampling time
  horizon: 20              # 4 s look-ahead: enough to stop from v_max under u_max
  sdmpc:
    q_com: 10.0            # COM tracking weight [1/m^2]
    q_formation: 10.0      # relative formation errors [1/m^2]
    r_input: 0.01          # force effort [1/N^2]: 10 N costs like 0.3 m of error
    v_bound_from: 1        # h: the current velocity is measured, not decided
  idmpc:
    q: 10.0                # output (25) tracking [1/m^2]
    r: 50.0                # Δ-velocity per step [s^2/m^2]; lower makes the central MPC ring
    iterations: 2          # n_max = 2, as in the paper's plate transport (Figure 4)
  pi:
    kp_ns_per_m: 60.0      # velocity loop ~4x faster than the robot's own damping
    ki_n_per_m: 120.0      # removes the damping's steady-state error
    rate_hz: 50.0          # the Robotino firmware's 50 Hz inner loop
  offset_free:             # offset-free MPC: estimate each robot's unmodelled disturbance (docs/results.md)
    sdmpc: false           # true: force estimate in (7)-(8) (force-driven robots); false: the paper's
    idmpc: false           # true: velocity-offset estimate in (24); made IDMPC worse, see docs/results.md
    force_walk_n: 1.0      # [N per T_s] random walk of the unmodelled force: follows sliding friction in ~1 s
    position_noise_m: 0.002    # [m] pose frame position noise (camera ~1-2 mm)
    velocity_noise_m_s: 0.01   # [m/s] pose frame velocity noise (differentiated positions)
    force_max_n: 8.0       # [N] |d|_inf bound, < u_max: a wrong estimate still leaves force to stop
    velocity_walk_m_s: 0.02    # [m/s per T_s] IDMPC: random walk of the velocity loop's offset
    velocity_max_m_s: 0.2      # [m/s] IDMPC: |δ|_inf bound, < v_max
  separation:              # robot-robot keep-out half-planes in the local QPs (not in the paper; docs/results.md, Faults)
    enabled: false         # off here: with it IDMPC's navigation scenarios stop short of the goal (issue 14 open)
    margin_m: 0.05         # [m] rim gap kept: d_min = diameter + margin = 0.42 m (camera error, velocity-loop lag)
    activation_m: 0.8      # [m] predicted centre distance that brings a neighbour in: below every formation's closest pair
    turn_rad: 0.1          # [rad] half-plane normals turned: a head-on pair gives way to its right (no face-off)
    tighten_m_s: 0.05      # [m/s] d_min + 0.05 m per second ahead: room for the others' plans to change
    slack_weight: 10000.0  # [1/m] exact L1 penalty: above the hard constraint's multipliers, feasible when it is not
    max_iter: 400          # PIQP iterations with half-planes: the slacks' multipliers (~1e4) slow the gap's closing
network:
  step_window: 10          # [steps] neighbours' plans, iterates, references within 2 s of our k
  neighbour_silence_s: 1.0 # [s] no command from a present robot's agent this long: hold (> T_s)

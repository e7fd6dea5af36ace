# Example fleet file for a real lab: install.sh copies it to /etc/palanquin/fleet.yaml (once; your
# edits are kept). Every robot, the camera PC and the lab router read this same file.
# Five Robotinos: four at the corners of a 1.6 m x 1.0 m rectangle and one in the middle (paper
# Section 4.2), as contract/data/fleets/five_plate.yaml.
fleet: lab                 # Zenoh key prefix palanquin/lab/...; deploy/zenoh/router-secure.json5 uses it
robot:
  mass_kg: 20.0            # Robotino 3 with beam, about 20 kg
  damping_ns_per_m: 10.0   # rolling and motor losses; 2 s velocity time constant
  diameter_m: 0.37         # footprint d (paper, Figure 7)
  u_max_n: 10.0            # 0.5 m/s^2 at 20 kg, near the firmware's 0.4 m/s^2
  du_max_n: 2.0            # per T_s; low jerk so a carried plate does not slip
  v_max_m_s: 0.5           # well inside the firmware's 0.8 m/s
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
    r: 50.0                # Δ-velocity per step [s^2/m^2]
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
network:
  # Robots are Zenoh PEERS that meet at one rendezvous: the palanquin-router service on the camera
  # PC (192.168.10.2). Every service listens on an ephemeral port (":0", so the agent and the
  # driver of one robot never fight over a port), connects to the rendezvous, and learns the
  # others' addresses from it by gossip; the peers then talk DIRECTLY (one hop) and keep talking
  # if the rendezvous goes down. For the secure set-up (TLS, passwords, access control) use the
  # client configuration instead: docs/deploy.md, "Secure network".
  mode: peer
  # udp/...?rel=1;mixed_rel=1 (the lab default, from docs/results.md "Lossy links"): Zenoh's
  # mixed-reliability link, one QUIC connection over UDP with the reliable keys on a stream and
  # the hot keys (frames, plans, iterates, references, commands) as datagrams. Over TCP a lost
  # segment holds every later message for >= 200 ms: with 5 % loss at 50 ms IDMPC met T_s = 0.2 s
  # only this way. The rendezvous listens on both (deploy/zenoh/router.json5); use
  # "tcp/192.168.10.2:7447" where UDP is blocked.
  listen: ["udp/0.0.0.0:0?rel=1;mixed_rel=1"]
  connect: ["udp/192.168.10.2:7447?rel=1;mixed_rel=1"]
  hot_reliability: best_effort  # hot keys best-effort: a lost one costs itself, its candidate covers it
  max_links: 2             # a tcp and a udp link may coexist per peer pair (both ends need >= 2)
  connect_timeout_s: 10.0  # a client retries udp/ and quic/ endpoints this long (a lossy link loses handshakes)
  shared_memory: false     # off: the robots are separate hosts
  multicast_scouting: false  # Wi-Fi multicast is unreliable; endpoints are explicit
  lease_s: 3.0             # a silent peer is dropped after 3 s (Zenoh's default is 10 s)
  pose_max_age_s: 0.5      # stop when the newest pose is older (2.5 T_s)
  slot_fraction: 0.8       # share of T_s a step may use before its deadline
driver:
  robotino: http://127.0.0.1   # restapid on the robot's own PC (the driver runs there)
  rate_hz: 20.0            # refresh the drive every 50 ms; the Robotino stops after 200 ms without

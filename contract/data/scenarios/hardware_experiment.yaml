scenario: hardware_experiment
description: >
  The paper's hardware experiment (Section 4.3, Figure 7): four robots of 0.37 m diameter
  start at rest from disparate positions, take up the formation, follow a centre-of-mass path
  given a priori (no mapping), shrink the formation when their distance sensors see the walls
  of a 1.2 m passage (the nominal formation is 1.57 m wide across the bodies) and reach the
  goal at full size. IDMPC with n_max = 1 and T_s = 0.2 s; no plate, as in the experiment.
fleet: four_hardware
start:                       # disparate, at rest; their centroid is [0, 0]
  r1: [-1.4, 1.6]
  r2: [-0.6, -1.6]
  r3: [1.5, -0.7]
  r4: [0.5, 0.7]
reference:
  path: [[0.0, 0.0], [7.0, 0.0], [9.0, 1.5]]   # the COM path, known before the run [m]
duration_s: 120.0            # to the goal in 68 s (SDMPC) or 99 s (IDMPC, n_max = 1)
world:
  bounds_m: [-3.5, -3.5, 12.0, 4.0]
  obstacles:                 # a room, and a wall across it with a 1.2 m passage, y in [-0.6, 0.6]
    - {name: south wall, polygon: [[-3.5, -3.5], [12.0, -3.5], [12.0, -3.2], [-3.5, -3.2]]}
    - {name: north wall, polygon: [[-3.5, 3.7], [12.0, 3.7], [12.0, 4.0], [-3.5, 4.0]]}
    - {name: west wall, polygon: [[-3.5, -3.2], [-3.2, -3.2], [-3.2, 3.7], [-3.5, 3.7]]}
    - {name: east wall, polygon: [[11.7, -3.2], [12.0, -3.2], [12.0, 3.7], [11.7, 3.7]]}
    - {name: passage south, polygon: [[4.0, -3.2], [4.4, -3.2], [4.4, -0.6], [4.0, -0.6]]}
    - {name: passage north, polygon: [[4.0, 0.6], [4.4, 0.6], [4.4, 3.7], [4.0, 3.7]]}
sensors:
  # The paper's experiment simulated its distance sensors; so does this one, with a planar
  # scanner on every robot. The Robotino's own infrared ring (4-30 cm) would see the passage's
  # wall only 0.3 m ahead, too late to shrink at any useful speed.
  scanner:
    robots: [r1, r2, r3, r4]
    fov_deg: 360.0
    beams: 120
    max_range_m: 3.0
    noise_std_m: 0.01

scenario: narrow_passage
description: >
  Five robots carry the plate straight through a single 1.3 m opening in a wall across a
  closed corridor. The opening is narrower than the nominal formation (1.0 m between the
  outer robots' centres, 1.37 m across their bodies): the formation must shrink to pass and
  grow back to full size before it reaches the goal.
fleet: five_transport
start:                       # the formation itself, COM at [0, 0]
  r1: [-0.8, 0.5]
  r2: [-0.8, -0.5]
  r3: [0.8, -0.5]
  r4: [0.8, 0.5]
  r5: [0.0, 0.0]
reference:
  goal: [8.5, 0.0]           # straight through the opening; the world is unknown to the robots
duration_s: 80.0             # to the goal in 47 s (SDMPC) or 61 s (IDMPC), then settling
plate:
  size_m: [2.0, 1.3]
  mass_kg: 10.0
  thickness_m: 0.012
  youngs_modulus_pa: 8.0e+9
  poisson_ratio: 0.3
  mesh: [20, 13]
  support_height_m: 0.45
  friction:
    gamma1: 0.2
    gamma2_s_per_m: 100.0
world:
  bounds_m: [-3.5, -3.5, 12.0, 3.5]
  obstacles:                 # a closed corridor 6 m wide; the cross wall leaves y in [-0.65, 0.65]
    - {name: south wall, polygon: [[-3.5, -3.3], [12, -3.3], [12, -3.0], [-3.5, -3.0]]}
    - {name: north wall, polygon: [[-3.5, 3.0], [12, 3.0], [12, 3.3], [-3.5, 3.3]]}
    - {name: west wall, polygon: [[-3.5, -3.0], [-3.2, -3.0], [-3.2, 3.0], [-3.5, 3.0]]}
    - {name: east wall, polygon: [[11.7, -3.0], [12.0, -3.0], [12.0, 3.0], [11.7, 3.0]]}
    - {name: cross wall south, polygon: [[4.0, -3.0], [4.4, -3.0], [4.4, -0.65], [4.0, -0.65]]}
    - {name: cross wall north, polygon: [[4.0, 0.65], [4.4, 0.65], [4.4, 3.0], [4.0, 3.0]]}
sensors:
  scanner:
    robots: [r1, r2, r3, r4, r5]
    fov_deg: 360.0
    beams: 180
    max_range_m: 4.0
    noise_std_m: 0.01
physics:
  dt_s: 0.002

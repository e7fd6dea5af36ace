scenario: plate_transport
description: >
  Five robots carry a plate to a goal through a world they do not know (paper Section 4.2,
  Figures 3-6): the straight route is blocked, the route below the block is a dead end, the
  route above it leads through a passage only the shrunken formation fits through.
fleet: five_transport
start:                       # the formation itself, COM at [0, 0]
  r1: [-0.8, 0.5]
  r2: [-0.8, -0.5]
  r3: [0.8, -0.5]
  r4: [0.8, 0.5]
  r5: [0.0, 0.0]
reference:
  goal: [12.0, 0.0]          # the COM's goal; the world between is unknown to the robots
duration_s: 130.0            # straight attempt, the dead end, the passage, the goal, settling
plate:
  size_m: [2.0, 1.3]
  mass_kg: 10.0             # an aluminium-faced honeycomb panel; the robots must slide under
  thickness_m: 0.012         # it to shrink the formation, against about gamma1 * m g / 5 = 4 N each
  youngs_modulus_pa: 8.0e+9
  poisson_ratio: 0.3
  mesh: [20, 13]
  support_height_m: 0.45
  friction:
    gamma1: 0.2              # PTFE-faced pads: sliding under the plate takes 4 of the 10 N
    gamma2_s_per_m: 100.0
world:
  bounds_m: [-2.0, -4.5, 16.0, 5.5]
  obstacles:                 # corridor walls, and a block that leaves only a 1.4 m passage above it
    - {name: south wall, polygon: [[-2, -4.3], [16, -4.3], [16, -4.0], [-2, -4.0]]}
    - {name: north wall, polygon: [[-2, 5.0], [16, 5.0], [16, 5.3], [-2, 5.3]]}
    - {name: block, polygon: [[6, -4.0], [7, -4.0], [7, 2.5], [6, 2.5]]}
    - {name: lintel, polygon: [[6, 3.9], [7, 3.9], [7, 5.0], [6, 5.0]]}
sensors:
  scanner:                   # a simulated lidar on every robot (the paper simulates them too)
    robots: [r1, r2, r3, r4, r5]
    fov_deg: 360.0
    beams: 180
    max_range_m: 4.0
    noise_std_m: 0.01
physics:
  dt_s: 0.002

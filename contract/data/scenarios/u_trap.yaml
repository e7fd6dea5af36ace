scenario: u_trap
description: >
  The failing case of issue 15, kept as a built-in world. A U-shaped dead end opens towards
  the start on the straight line to the goal, then comes an S-bend. When the U's back wall
  comes into view the new path turns back by about 150 degrees; the reference has to brake
  before it reverses, and the S-bend's corners have to be taken slowly enough that the
  formation does not cut them.
fleet: five_maze
start:                       # the formation itself, COM at [0, 0]
  r1: [-0.8, 0.5]
  r2: [-0.8, -0.5]
  r3: [0.8, -0.5]
  r4: [0.8, 0.5]
  r5: [0.0, 0.0]
reference:
  goal: [15.5, 0.0]          # behind the U and the S-bend; the world is unknown to the robots
duration_s: 200.0
world:
  bounds_m: [-2.5, -3.5, 17.5, 3.5]
  obstacles:
    - {name: south wall, polygon: [[-2.5, -3.5], [17.5, -3.5], [17.5, -3.2], [-2.5, -3.2]]}
    - {name: north wall, polygon: [[-2.5, 3.2], [17.5, 3.2], [17.5, 3.5], [-2.5, 3.5]]}
    - {name: west wall, polygon: [[-2.5, -3.2], [-2.2, -3.2], [-2.2, 3.2], [-2.5, 3.2]]}
    - {name: east wall, polygon: [[17.2, -3.2], [17.5, -3.2], [17.5, 3.2], [17.2, 3.2]]}
    # the U: open towards the start, inside y in [-1.1, 1.1], back wall at x = 8.8
    - {name: U north arm, polygon: [[2.0, 1.1], [9.0, 1.1], [9.0, 1.3], [2.0, 1.3]]}
    - {name: U south arm, polygon: [[2.0, -1.3], [9.0, -1.3], [9.0, -1.1], [2.0, -1.1]]}
    - {name: U back, polygon: [[8.8, -1.1], [9.0, -1.1], [9.0, 1.1], [8.8, 1.1]]}
    # the S-bend: a wall from the south, then one from the north, 2 m apart
    - {name: S first wall, polygon: [[11.0, -3.2], [11.3, -3.2], [11.3, 1.0], [11.0, 1.0]]}
    - {name: S second wall, polygon: [[13.3, -1.0], [13.6, -1.0], [13.6, 3.2], [13.3, 3.2]]}
sensors:
  scanner:
    robots: [r1, r2, r3, r4, r5]
    fov_deg: 360.0
    beams: 180
    max_range_m: 4.0
    noise_std_m: 0.01

scenario: maze
description: >
  Five robots find their way to a goal through an unknown maze with two dead ends. The
  straight route leads into a pocket; the shorter way around it (above) is a corridor closed
  at its far end. Only because the pocket's walls are memorised does the formation, on
  leaving the upper corridor, go around below the pocket instead of straight back into it.
fleet: five_maze
start:                       # the formation itself, COM at [0, 0]
  r1: [-0.8, 0.5]
  r2: [-0.8, -0.5]
  r3: [0.8, -0.5]
  r4: [0.8, 0.5]
  r5: [0.0, 0.0]
reference:
  goal: [14.0, 0.0]          # behind the pocket's back wall; the maze is unknown to the robots
duration_s: 220.0            # to the goal in 123 s (SDMPC) or 193 s (IDMPC), then settling
world:
  bounds_m: [-3.5, -7.0, 17.5, 7.0]
  obstacles:
    - {name: south wall, polygon: [[-3.5, -7.0], [17.5, -7.0], [17.5, -6.7], [-3.5, -6.7]]}
    - {name: north wall, polygon: [[-3.5, 6.7], [17.5, 6.7], [17.5, 7.0], [-3.5, 7.0]]}
    - {name: west wall, polygon: [[-3.5, -6.7], [-3.2, -6.7], [-3.2, 6.7], [-3.5, 6.7]]}
    - {name: east wall, polygon: [[17.2, -6.7], [17.5, -6.7], [17.5, 6.7], [17.2, 6.7]]}
    # the pocket (dead end 1): open towards the start, y in [-2.2, 1.6], back wall at x = 9
    - {name: pocket top, polygon: [[2.0, 1.6], [11.2, 1.6], [11.2, 1.8], [2.0, 1.8]]}
    - {name: pocket bottom, polygon: [[2.0, -2.4], [9.2, -2.4], [9.2, -2.2], [2.0, -2.2]]}
    - {name: pocket back, polygon: [[9.0, -2.2], [9.2, -2.2], [9.2, 1.6], [9.0, 1.6]]}
    # the upper corridor (dead end 2): above the pocket, closed at x = 11
    - {name: upper end, polygon: [[11.0, 1.8], [11.2, 1.8], [11.2, 6.7], [11.0, 6.7]]}
sensors:
  scanner:
    robots: [r1, r2, r3, r4, r5]
    fov_deg: 360.0
    beams: 180
    max_range_m: 4.0
    noise_std_m: 0.01

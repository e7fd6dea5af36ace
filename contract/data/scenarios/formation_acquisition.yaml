scenario: formation_acquisition
description: >
  Four robots start at rest from disparate positions and take up a rectangle around [5, 5]
  with constant setpoints (paper Section 4.1, Figure 2).
fleet: four_rectangle
start:                     # [m]; the starting COM is [3.1, 3.4], 2.3 m from the setpoint
  r1: [0.5, 1.0]
  r2: [6.0, 0.5]
  r3: [5.0, 6.5]
  r4: [1.0, 5.5]
reference:
  com: [5.0, 5.0]          # constant COM setpoint [m]; offsets from the fleet file
duration_s: 30.0           # long enough to settle from 2.3 m away at 0.5 m/s

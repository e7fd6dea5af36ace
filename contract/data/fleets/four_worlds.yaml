# The generated-worlds batch (issue 15, tests/scenarios/test_generated_worlds.py): five_maze's
# robots, controller and navigation without the middle robot. The four corner robots span the
# same 1.6 m x 1.0 m rectangle, so every passage, corner and clearance question is the same; one
# agent fewer makes a run of the batch cheaper.
extends: five_maze
fleet: four-worlds
robots:                    # the five_plate corners, counter-clockwise from the top left
  - {id: r1, marker: 1, offset: [-0.8, 0.5]}
  - {id: r2, marker: 2, offset: [-0.8, -0.5]}
  - {id: r3, marker: 3, offset: [0.8, -0.5]}
  - {id: r4, marker: 4, offset: [0.8, 0.5]}

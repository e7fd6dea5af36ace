# The paper's hardware experiment (Section 4.3, Figure 7): four Robotinos of 0.37 m diameter in
# the 2.0 m x 1.2 m rectangle, IDMPC with n_max = 1 at T_s = 0.2 s, following a COM path given
# a priori (no mapping) and shrinking the formation where their distance sensors see obstacles.
extends: four_rectangle
fleet: four-hw
robot:
  diameter_m: 0.37           # the paper's robots (Figure 7)
controller:
  scheme: idmpc
  idmpc:
    iterations: 1            # n_max = 1, as in Figure 7
navigation:
  mapper: r4                 # front left; with map_obstacles false it only times and scales
  map_obstacles: false       # the COM path is given a priori in the scenario (reference.path)
  margin_m: 0.1
  scaling:
    min_scale: 0.5           # 2.0 x 1.2 m -> 1.0 x 0.6 m: 0.97 m across the bodies
    shrink_below_m: 1.2      # sensors see the passage's wall early enough to finish shrinking
    grow_above_m: 1.5        # hysteresis: grow back once everything is farther than this
    hold_s: 1.0              # ... for this long
    rate_per_s: 0.1          # 1 -> 0.5 in about 7 s with the acceleration ramps
    accel_per_s2: 0.05
  timing:
    v_max_m_s: 0.2           # COM reference speed on the a-priori path
    a_max_m_s2: 0.05
    corner_cluster_m: 0.5    # [m] closer vertices share their whole turn's speed (as in every fleet)
    replan_lead_in: true     # as in every fleet (an a-priori path is never replanned)
    corner_reserve_m: 0.03   # [m] of margin_m the reference may cut a corner by, on an arc (<= margin_m / 2)

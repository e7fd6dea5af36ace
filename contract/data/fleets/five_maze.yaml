# The five_transport fleet without a plate to carry (the maze scenario): the same robots,
# formation and mapping robot, with a quicker reference and quicker shrinking, since no
# friction-held plate limits the accelerations.
extends: five_transport
navigation:
  scaling:
    rate_per_s: 0.1          # 1 -> 0.6 in about 5 s
    accel_per_s2: 0.1
  timing:
    v_max_m_s: 0.4           # COM reference speed, inside the robots' 0.5 m/s
    a_max_m_s2: 0.1

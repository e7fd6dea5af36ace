# The five_plate fleet with the navigation pipeline of Section 4.2 switched on: the front-left
# robot (r4 when driving towards +x) maps, plans and times the reference for everyone.
extends: five_plate
navigation:
  mapper: r4                 # front left: the paper's mapping robot
  plate_size_m: [2.0, 1.3]   # the smallest scale must keep this plate supported
  margin_m: 0.1              # beyond the robots' rim: map shortfall (3 cm + noise) and tracking error
  reference_ahead: true      # Reference(k+1) from frame k, computed after command k: no robot waits for it
  held_s: 1.0                # [s] a smallest formation held at rest this long by the waiting rule: replan
  scaling:
    min_scale: 0.6           # 1.6 x 1.0 m -> 0.96 x 0.6 m: fits a 1.4 m passage with margin
    shrink_below_m: 1.0      # an obstacle within 1 m of any robot's rim starts the shrinking
    grow_above_m: 1.3        # hysteresis: grow back only when everything is farther than this
    hold_s: 1.0              # ... for this long
    rate_per_s: 0.05         # 1 -> 0.6 in 8 s: slow enough for the friction
  timing:
    v_max_m_s: 0.25          # COM reference speed, half the robots' limit
    a_max_m_s2: 0.05         # gentle: a tenth of what the robots can do
    tracking_error_m: 0.3    # predicted COM lag that halves the speed (IDMPC lags ~0.1 m by design)
    corner_cluster_m: 0.5    # [m] closer vertices share their whole turn's speed (octagon edge ~0.24 m)
    replan_lead_in: true     # replans brake along the old path to a junction turned within a_max
    corner_reserve_m: 0.03   # [m] of margin_m the reference may cut a corner by, on an arc (<= margin_m / 2)

# five_maze with issue 15's opt-in reference at replans and corners (the u_trap scenario): the
# timing's defaults keep the built-in scenarios as they were; this variant turns both options on.
extends: five_maze
navigation:
  timing:
    corner_cluster_m: 0.5    # [m] closer vertices share their whole turn's speed (octagon edge ~0.24 m)
    replan_lead_in: true     # replans brake along the old path to a junction turned within a_max

scenario: plate_hold
description: >
  Five robots of the five_plate fleet carry a 2.0 m x 1.3 m plywood plate, held only by friction,
  0.5 m to a nearby setpoint in free space (paper Section 4.2 without obstacles).
fleet: five_plate
start:                     # [m]; the formation itself, COM at [1.0, 1.0]
  r1: [0.2, 1.5]
  r2: [0.2, 0.5]
  r3: [1.8, 0.5]
  r4: [1.8, 1.5]
  r5: [1.0, 1.0]
reference:
  com: [1.5, 1.0]          # 0.5 m along x
duration_s: 12.0           # 0.5 m at <= 0.5 m/s with gentle accelerations, then settling
plate:
  size_m: [2.0, 1.3]       # covers the 1.6 m x 1.0 m formation with 0.15-0.2 m margins
  mass_kg: 15.0
  thickness_m: 0.012       # 12 mm plywood
  youngs_modulus_pa: 8.0e+9
  poisson_ratio: 0.3
  mesh: [20, 13]
  pose: [1.0, 1.0, 0.0]    # centred on the formation
  support_height_m: 0.45
  friction:
    gamma1: 0.5            # rubber pad on wood
    gamma2_s_per_m: 100.0  # 1 cm/s of slip reaches 76 % of the Coulomb force
world:
  bounds_m: [-0.5, -0.5, 3.0, 2.5]
physics:
  dt_s: 0.002

# Robustness matrix (--matrix drivetrain-variants): bumps, the step and ISO 8608 class C
# on cars whose drivetrain differs from the prediction model's: a backlash of 1 or 3
# degrees (2 nominal), half-shafts of 4000 or 9000 N m/rad (6000) (README: "The flank
# hold").
scenarios:
  b2x40-30: {bump: {height_m: 0.02, length_m: 0.40, speed_kmh: 30}}
  b3x25-30: {bump: {height_m: 0.03, length_m: 0.25, speed_kmh: 30}}
  b4x40-15: {bump: {height_m: 0.04, length_m: 0.40, speed_kmh: 15}}
  b25x35-20: {bump: {height_m: 0.025, length_m: 0.35, speed_kmh: 20}}
  b3x30-38: {bump: {height_m: 0.03, length_m: 0.30, speed_kmh: 38}}
  step: step
  iso8608-c: iso8608-c
plants:
  lash1deg: {drivetrain.backlash_total_deg: 1.0}
  lash3deg: {drivetrain.backlash_total_deg: 3.0}
  shaft4000: {drivetrain.halfshaft_stiffness_nm_rad: 4000.0}
  shaft9000: {drivetrain.halfshaft_stiffness_nm_rad: 9000.0}
cells:
  - {scenario: b2x40-30, plant: lash1deg}
  - {scenario: b3x25-30, plant: lash1deg}
  - {scenario: b4x40-15, plant: lash1deg}
  - {scenario: b25x35-20, plant: lash1deg}
  - {scenario: b3x30-38, plant: lash1deg}
  - {scenario: step, plant: lash1deg}
  - {scenario: iso8608-c, plant: lash1deg}
  - {scenario: b2x40-30, plant: lash3deg}
  - {scenario: b3x25-30, plant: lash3deg}
  - {scenario: b4x40-15, plant: lash3deg}
  - {scenario: b25x35-20, plant: lash3deg}
  - {scenario: b3x30-38, plant: lash3deg}
  - {scenario: step, plant: lash3deg}
  - {scenario: iso8608-c, plant: lash3deg}
  - {scenario: b2x40-30, plant: shaft4000}
  - {scenario: b3x25-30, plant: shaft4000}
  - {scenario: b4x40-15, plant: shaft4000}
  - {scenario: b25x35-20, plant: shaft4000}
  - {scenario: b3x30-38, plant: shaft4000}
  - {scenario: step, plant: shaft4000}
  - {scenario: iso8608-c, plant: shaft4000}
  - {scenario: b2x40-30, plant: shaft9000}
  - {scenario: b3x25-30, plant: shaft9000}
  - {scenario: b4x40-15, plant: shaft9000}
  - {scenario: b25x35-20, plant: shaft9000}
  - {scenario: b3x30-38, plant: shaft9000}
  - {scenario: step, plant: shaft9000}
  - {scenario: iso8608-c, plant: shaft9000}

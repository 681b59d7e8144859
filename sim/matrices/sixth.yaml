# Robustness matrix (--matrix sixth), made after the flank hold was chosen: bumps and
# step-asym on the nominal car and on three cars that change delay, lag, mass, lash and
# half-shafts together (README: "The flank hold").
scenarios:
  b18x30-26: {bump: {height_m: 0.018, length_m: 0.30, speed_kmh: 26}}
  b28x40-34: {bump: {height_m: 0.028, length_m: 0.40, speed_kmh: 34}}
  b33x25-17: {bump: {height_m: 0.033, length_m: 0.25, speed_kmh: 17}}
  b45x45-28: {bump: {height_m: 0.045, length_m: 0.45, speed_kmh: 28}}
  b24x22-44: {bump: {height_m: 0.024, length_m: 0.22, speed_kmh: 44}}
  b38x55-21: {bump: {height_m: 0.038, length_m: 0.55, speed_kmh: 21}}
  step-asym: step-asym
  iso8608-c: iso8608-c
plants:
  c1: {mass_kg: 510, pure_delay_s: 0.11, drivetrain.backlash_total_deg: 2.5}
  c2: {mass_kg: 600, lag_s: 0.15, drivetrain.halfshaft_stiffness_nm_rad: 5000.0}
  c3: {pure_delay_s: 0.09, lag_s: 0.175, drivetrain.backlash_total_deg: 1.5}
cells:
  - {scenario: b18x30-26, plant: nominal}
  - {scenario: b28x40-34, plant: nominal}
  - {scenario: b33x25-17, plant: nominal}
  - {scenario: b45x45-28, plant: nominal}
  - {scenario: b24x22-44, plant: nominal}
  - {scenario: b38x55-21, plant: nominal}
  - {scenario: step-asym, plant: nominal}
  - {scenario: b18x30-26, plant: c1}
  - {scenario: b28x40-34, plant: c1}
  - {scenario: b38x55-21, plant: c1}
  - {scenario: iso8608-c, plant: c1}
  - {scenario: b33x25-17, plant: c2}
  - {scenario: b45x45-28, plant: c2}
  - {scenario: b24x22-44, plant: c2}
  - {scenario: step-asym, plant: c2}
  - {scenario: b18x30-26, plant: c3}
  - {scenario: b24x22-44, plant: c3}
  - {scenario: b45x45-28, plant: c3}
  - {scenario: iso8608-c, plant: c3}

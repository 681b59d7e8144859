# Robustness matrix (--matrix ninth), made after the lash-aware controller was packaged
# and run once per controller: bumps and curve-bump on the nominal car, and bumps and
# the step on three cars of other delay, lag, mass and drivetrain (README: "The
# lash-aware controller, packaged").
scenarios:
  b22x35-36: {bump: {height_m: 0.022, length_m: 0.35, speed_kmh: 36}}
  b36x28-24: {bump: {height_m: 0.036, length_m: 0.28, speed_kmh: 24}}
  b16x40-19: {bump: {height_m: 0.016, length_m: 0.40, speed_kmh: 19}}
  b42x50-33: {bump: {height_m: 0.042, length_m: 0.50, speed_kmh: 33}}
  b27x26-42: {bump: {height_m: 0.027, length_m: 0.26, speed_kmh: 42}}
  b30x60-16: {bump: {height_m: 0.030, length_m: 0.60, speed_kmh: 16}}
  step: step
  curve-bump: curve-bump
plants:
  d1: {pure_delay_s: 0.105, lag_s: 0.14, mass_kg: 530}
  d2: {mass_kg: 640, drivetrain.backlash_total_deg: 2.2, drivetrain.halfshaft_stiffness_nm_rad: 7000.0}
  d3: {pure_delay_s: 0.095, lag_s: 0.17, mass_kg: 470}
cells:
  - {scenario: b22x35-36, plant: nominal}
  - {scenario: b36x28-24, plant: nominal}
  - {scenario: b16x40-19, plant: nominal}
  - {scenario: b42x50-33, plant: nominal}
  - {scenario: b27x26-42, plant: nominal}
  - {scenario: b30x60-16, plant: nominal}
  - {scenario: curve-bump, plant: nominal}
  - {scenario: b22x35-36, plant: d1}
  - {scenario: b16x40-19, plant: d1}
  - {scenario: b42x50-33, plant: d1}
  - {scenario: step, plant: d1}
  - {scenario: b36x28-24, plant: d2}
  - {scenario: b27x26-42, plant: d2}
  - {scenario: b30x60-16, plant: d2}
  - {scenario: step, plant: d2}
  - {scenario: b22x35-36, plant: d3}
  - {scenario: b36x28-24, plant: d3}
  - {scenario: b16x40-19, plant: d3}
  - {scenario: curve-bump, plant: d3}
  - {scenario: b27x26-42, plant: d3}

# Robustness matrix (--matrix fifth): bumps, and ISO 8608 class B and C after a
# full-torque pull-away (the mass estimate's cue), on the nominal car and on four cars of
# other mass, delay and lag (README: "The car's mass").
scenarios:
  b3x45-25: {bump: {height_m: 0.03, length_m: 0.45, speed_kmh: 25}}
  b22x28-32: {bump: {height_m: 0.022, length_m: 0.28, speed_kmh: 32}}
  b45x35-18: {bump: {height_m: 0.045, length_m: 0.35, speed_kmh: 18}}
  b35x22-42: {bump: {height_m: 0.035, length_m: 0.22, speed_kmh: 42}}
  pa-b: scenarios/pullaway-iso8608-b.yaml
  pa-c: scenarios/pullaway-iso8608-c.yaml
plants:
  m460: {mass_kg: 460}
  m520-d105: {mass_kg: 520, pure_delay_s: 0.105}
  m590-l170: {mass_kg: 590, lag_s: 0.17}
  m700: {mass_kg: 700}
cells:
  - {scenario: b3x45-25, plant: nominal}
  - {scenario: b22x28-32, plant: nominal}
  - {scenario: b45x35-18, plant: nominal}
  - {scenario: b35x22-42, plant: nominal}
  - {scenario: b3x45-25, plant: m460}
  - {scenario: b22x28-32, plant: m460}
  - {scenario: b45x35-18, plant: m460}
  - {scenario: pa-b, plant: m460}
  - {scenario: b35x22-42, plant: m520-d105}
  - {scenario: b3x45-25, plant: m520-d105}
  - {scenario: pa-c, plant: m520-d105}
  - {scenario: b22x28-32, plant: m590-l170}
  - {scenario: b45x35-18, plant: m590-l170}
  - {scenario: pa-b, plant: m590-l170}
  - {scenario: b3x45-25, plant: m700}
  - {scenario: b35x22-42, plant: m700}
  - {scenario: pa-c, plant: m700}

# Robustness matrix (quadgw study robustness --matrix fourth), made up to look for harm
# after the packaged matrix's weights were chosen: bumps the packaged matrix does not
# have, step-asym and ISO 8608 class B, on the nominal car and on three cars of other
# delay, lag and mass (README: "Choosing on the training cells").
scenarios:
  b25x35-20: {bump: {height_m: 0.025, length_m: 0.35, speed_kmh: 20}}
  b35x30-38: {bump: {height_m: 0.035, length_m: 0.30, speed_kmh: 38}}
  b15x25-28: {bump: {height_m: 0.015, length_m: 0.25, speed_kmh: 28}}
  b40x60-22: {bump: {height_m: 0.04, length_m: 0.60, speed_kmh: 22}}
  b20x20-35: {bump: {height_m: 0.02, length_m: 0.20, speed_kmh: 35}}
  step-asym: step-asym
  iso8608-b: iso8608-b
plants:
  d110-l150: {pure_delay_s: 0.11, lag_s: 0.15}
  m480-d95: {mass_kg: 480, pure_delay_s: 0.095}
  m620-l180: {mass_kg: 620, lag_s: 0.18}
cells:
  - {scenario: b25x35-20, plant: nominal}
  - {scenario: b35x30-38, plant: nominal}
  - {scenario: b15x25-28, plant: nominal}
  - {scenario: b40x60-22, plant: nominal}
  - {scenario: b20x20-35, plant: nominal}
  - {scenario: step-asym, plant: nominal}
  - {scenario: iso8608-b, plant: nominal}
  - {scenario: b25x35-20, plant: d110-l150}
  - {scenario: b35x30-38, plant: d110-l150}
  - {scenario: b20x20-35, plant: d110-l150}
  - {scenario: step-asym, plant: d110-l150}
  - {scenario: b15x25-28, plant: m480-d95}
  - {scenario: b40x60-22, plant: m480-d95}
  - {scenario: b20x20-35, plant: m480-d95}
  - {scenario: iso8608-b, plant: m480-d95}
  - {scenario: b25x35-20, plant: m620-l180}
  - {scenario: b35x30-38, plant: m620-l180}
  - {scenario: b40x60-22, plant: m620-l180}
  - {scenario: step-asym, plant: m620-l180}

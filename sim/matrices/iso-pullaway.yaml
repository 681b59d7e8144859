# Robustness matrix (--matrix iso-pullaway): the ISO 8608 roads A, B and C after a
# full-torque pull-away to 40 km/h at the cruise torque, on cars of 443 to 620 kg
# (README: "The car's mass").
scenarios:
  pa-a: scenarios/pullaway-iso8608-a.yaml
  pa-b: scenarios/pullaway-iso8608-b.yaml
  pa-c: scenarios/pullaway-iso8608-c.yaml
plants:
  m443: {mass_kg: 443}
  m480-d95: {mass_kg: 480, pure_delay_s: 0.095}
  m500: {mass_kg: 500}
  m620: {mass_kg: 620}
cells:
  - {scenario: pa-a, plant: nominal}
  - {scenario: pa-b, plant: nominal}
  - {scenario: pa-c, plant: nominal}
  - {scenario: pa-a, plant: m443}
  - {scenario: pa-b, plant: m443}
  - {scenario: pa-c, plant: m443}
  - {scenario: pa-a, plant: m480-d95}
  - {scenario: pa-b, plant: m480-d95}
  - {scenario: pa-a, plant: m500}
  - {scenario: pa-b, plant: m500}
  - {scenario: pa-b, plant: m620}
  - {scenario: pa-c, plant: m620}

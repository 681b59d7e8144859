# Robustness matrix (--matrix coasting): ISO 8608 class C and D after the pull-away,
# driven at the coasting request (-1.5 N m), where small corrections cross the
# drivetrain's lash again and again (README: "The flank hold").
scenarios:
  coast-c: scenarios/coast-iso8608-c.yaml
  coast-d: scenarios/coast-iso8608-d.yaml
plants:
  m480: {mass_kg: 480}
  d115: {pure_delay_s: 0.115}
cells:
  - {scenario: coast-c, plant: nominal}
  - {scenario: coast-d, plant: nominal}
  - {scenario: coast-c, plant: m480}
  - {scenario: coast-d, plant: m480}
  - {scenario: coast-c, plant: d115}
  - {scenario: coast-d, plant: d115}

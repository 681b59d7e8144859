# Seed Section 6.3 (ZEBRA proof-of-concept test): full motor torque up to 30 km/h, then
# release to a marginally negative torque and cross a 3 cm high, 25 cm long speed bump.
# Bump shape (our choice): flat top with raised-cosine ramps of 7.5 cm, 10 cm plateau.
name: zebra-bump
description: >-
  Full torque to 30 km/h, release to -1.5 N m, cross a 3 cm x 25 cm speed bump.
duration_s: 8.5
initial_speed_kmh: 0.0
start_station_m: 10.0
# KPI window (CG station): front wheels 0.5 m before the bump to ~1.2 s after the rear
# wheels leave it (bump 45.00-45.25 m, a = 0.96 m, b = 0.726 m).
event_start_m: 43.5
event_end_m: 56.0
road:
  kind: bump
  start_m: 45.0
  height_m: 0.03
  length_m: 0.25
  ramp_m: 0.075
  sides: both
route:
  # straight route, base point fixed (a test track near Guildford, Surrey)
  base_lat_deg: 51.2431
  base_lon_deg: -0.5895
  heading_deg: 72.0
  origin_east_m: -30.0
  origin_north_m: 12.0
  length_m: 120.0
driver:
  - {torque_nm: 57.0, until_speed_kmh: 30.0, comfort_enable: true}
  - {torque_nm: -1.5, ramp_s: 0.1, comfort_enable: true}

# A bend with a bump in it: 30 m straight, a 40 m radius arc through 60 deg to the left
# (42 m), then straight; a 3 cm, 25 cm long bump at station 45 m, inside the arc.
# Localisation, preview and the survey off a straight line; cruise at ~30 km/h.
name: curve-bump
description: >-
  Bump inside a 40 m radius left bend at ~30 km/h, cruise torque.
duration_s: 7.0
initial_speed_kmh: 30.0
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
  kind: curve
  straight_m: 30.0
  radius_m: 40.0
  angle_deg: 60.0
  base_lat_deg: 51.2431
  base_lon_deg: -0.5895
  heading_deg: 72.0
  origin_east_m: -30.0
  origin_north_m: 12.0
  length_m: 120.0
driver:
  - {torque_nm: 3.0}

# Seed scenario 1 (Sections 4.2, 5.2): symmetric 20 mm positive step at 40 km/h with zero
# torque demand; the run starts at speed.
name: step
description: >-
  Symmetric 20 mm step at 40 km/h, zero torque demand.
duration_s: 4.5
initial_speed_kmh: 40.0
start_station_m: 10.0
# KPI window (CG station): 0.5 m before the front wheels reach the step to ~1 s after
# the rear wheels pass it.
event_start_m: 38.5
event_end_m: 52.0
road:
  kind: step
  start_m: 40.0
  height_m: 0.02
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
  - {torque_nm: 0.0}

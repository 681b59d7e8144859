name: coast-iso8608-d
description: pull-away at full torque to 40 km/h, then ISO 8608 class D coasting torque
duration_s: 15.0
initial_speed_kmh: 0.0
start_station_m: 0.0
event_start_m: 40.0
event_end_m: 130.0
road:
  kind: iso8608
  iso_class: D
  seed: 860803
  n_min_cycles_m: 0.02
  n_max_cycles_m: 5.0
  coherence_decay: 2.0
  track_m: 1.09
  fade_in_m: 5.0
route:
  base_lat_deg: 51.2431
  base_lon_deg: -0.5895
  heading_deg: 72.0
  origin_east_m: -30.0
  origin_north_m: 12.0
  length_m: 200.0
driver:
- torque_nm: 57.0
  until_speed_kmh: 40.0
  comfort_enable: false
- torque_nm: -1.5
  ramp_s: 0.3
  until_station_m: 32.0
  comfort_enable: false
- torque_nm: -1.5
  comfort_enable: true


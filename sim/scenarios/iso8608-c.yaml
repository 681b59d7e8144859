# ISO 8608 class C random road (seed Section 5.8 uses classes A and B), ~40 km/h.
# G_d(n0) at n0 = 0.1 cycles/m is the class's geometric mean, waviness 2, band
# 0.02-5 cycles/m, seeded; right track partially coherent with the left (sim/road.py).
# The motor torque holds ~40 km/h on a flat road (drag + rolling resistance).
name: iso8608-c
description: >-
  ISO 8608 class C random road at ~40 km/h, cruise torque.
duration_s: 10.0
initial_speed_kmh: 40.0
start_station_m: 10.0
event_start_m: 20.0
event_end_m: 110.0
road:
  kind: iso8608
  iso_class: C
  seed: 860803
  n_min_cycles_m: 0.02
  n_max_cycles_m: 5.0
  coherence_decay: 2.0
  track_m: 1.09
  fade_in_m: 5.0
route:
  # straight route, base point fixed (a test track near Guildford, Surrey)
  base_lat_deg: 51.2431
  base_lon_deg: -0.5895
  heading_deg: 72.0
  origin_east_m: -30.0
  origin_north_m: 12.0
  length_m: 200.0
driver:
  - {torque_nm: 4.2}

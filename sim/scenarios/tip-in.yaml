# Tip-in (seed Sections 2.2 and 6.2, Fig. 25): a torque step from rest on a flat road;
# shows the inverter's ~100 ms pure delay and ~160 ms first-order lag.
name: tip-in
description: >-
  Motor torque step 0 -> 40 N m at t = 0.5 s from rest, flat road.
duration_s: 3.0
initial_speed_kmh: 0.0
start_station_m: 10.0
event_start_m: 10.0
event_end_m: 14.0
road:
  kind: flat
route:
  # straight route, base point fixed (a test track near Guildford, Surrey)
  base_lat_deg: 51.2431
  base_lon_deg: -0.5895
  heading_deg: 72.0
  origin_east_m: -30.0
  origin_north_m: 12.0
  length_m: 120.0
driver:
  - {torque_nm: 0.0, until_time_s: 0.5, comfort_enable: false}
  - {torque_nm: 40.0, comfort_enable: false}

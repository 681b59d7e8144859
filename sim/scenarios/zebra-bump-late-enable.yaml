# zebra-bump with the comfort function enabled only after the torque release (from CG
# station 38 m, 5.5 m before the KPI window). In zebra-bump the NMPC also tracks the eq-37
# reference through the release (100 ms delay + 160 ms lag): it takes out the speed the
# passive car gains while its torque is still falling and enters the bump about 2.4 km/h
# slower, which lowers the bump's excitation too. Here both runs enter at the same speed,
# so the KPI reductions are the bump's alone.
name: zebra-bump-late-enable
description: >-
  zebra-bump, comfort function enabled after the torque release: same entry speed.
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
  - {torque_nm: 57.0, until_speed_kmh: 30.0, comfort_enable: false}
  - {torque_nm: -1.5, ramp_s: 0.1, until_station_m: 38.0, comfort_enable: false}
  - {torque_nm: -1.5, comfort_enable: true}

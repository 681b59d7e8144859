# quadgw gateway configuration (the packaged default). Every key is optional; a missing key
# takes the value shown here. `quadgw check-config FILE` validates a file without running.

bus:
  interface: virtual      # virtual (in-process, for the demo) or socketcan (can0, vcan0)
  channel: quadgw         # python-can channel: a virtual bus name, or can0 / vcan0
  bitrate: 500000         # bit/s, used by the can0 bring-up (systemd/), informational here
  rx_buffer_bytes: 1048576  # socketcan: kernel receive queue asked for (0: the kernel's default)

loop:
  time_scale: 1.0         # stretch every period, timeout and rate limit by this factor (1 = real time)
  max_lag_periods: 5.0    # a cycle this many periods late counts as lagging (fault)
  phase_align: true       # place the deadlines just after the wheel-speed frames arrive
  phase_margin_ms: 0.5    # ... this long after them (scaled ms)
  wake_window_ms: 2.0     # with phase_align: a cycle starts when its wheel-speed frame is stored,
                          # at most this long before its deadline and, while the frame is late, after it
                          # (scaled ms; 0: on the deadline)
  receive: inline         # inline: the loop reads the bus itself between cycles (one thread);
                          # thread: python-can's Notifier thread stores frames beside the loop

safety:
  corr_max_nm: 15.0       # absolute limit of the torque correction at the motor, N m
  rate_up_nm_per_s: 1500.0    # per-frame rate limit while the correction grows in magnitude
  rate_down_nm_per_s: 3000.0  # per-frame rate limit while it shrinks (a fault still zeroes at once)
  window_s: 0.25          # window of the per-window change limit
  window_max_delta_nm: 25.0   # largest change of the correction within one window
  torque_min_nm: -30.0    # motor torque limits on request + correction, N m
  torque_max_nm: 57.0
  speed_min_kmh: 5.0      # the comfort function is active only inside this speed window
  speed_max_kmh: 60.0
  recovery_s: 0.2         # inputs must be healthy this long before leaving the fault state

route:
  map: null               # route map CSV (station_m,east_m,north_m,z_left_m,z_right_m); null = none
  max_lateral_m: 2.0      # a GPS fix farther than this from the route invalidates localisation
  max_innovation_m: 1.0   # a fix this far from the dead-reckoned station invalidates it
  min_solution_type: 3    # 3 RTK float, 4 RTK fixed
  min_satellites: 5
  gps_latency_s: 0.02     # age of a GPS fix when its frame arrives (the wait for the cycle is added)
  gps_gain: 0.2           # complementary-filter gain of a fix against wheel odometry

controller:
  kind: nmpc              # nmpc, or passive (the gateway on the bus, correction zero)
  speed_ref_tau_s: 2.0    # the reference speed (eq 37 integrated) follows the measured one this slowly
  twist_gain_rate: 20.0   # drivetrain twist observer (model.halfshaft_stiffness > 0 only): gain of the
                          # measured twist rate's innovation (motor speed / gear ratio - rear wheels' mean), 1/s
  twist_gain: 0.5         # ... and on the twist, below 1 (0 and 0: open loop)
  flank_hold:             # after the total torque crosses zero away from the request, keep it on that
    enabled: true         # side of the drivetrain's lash (gateway/flank.py; README)
    hold_m: 3.0           # ... for this much travel (the rear axle past what the front axle met)
    margin_nm: 0.3        # ... at least this far beyond zero, N m
  nmpc:                   # the NMPC (nmpc/ocp.py: NmpcSettings); chosen on the robustness matrix (README)
    steps: [0.01, 0.01, 0.01, 0.01, 0.05, 0.05, 0.05, 0.05]  # horizon after the delay, s
    substep: 0.01         # RK4 substep, s
    iterations: 1         # Gauss-Newton iterations per cycle after the inputs (real-time iteration)
    qp_solver: daqp       # daqp, qpoases, osqp or hpipm
    q_acc: 3.0            # acceleration error (eqs 34-37)
    q_terminal: 0.01      # terminal acceleration error
    r_du: 0.0005          # change of correction
    r_u: 1.0e-06          # correction
    q_speed: 0.0          # speed lost against the reference speed (0: eq 35, the acceleration alone;
                          # giving the speed back after a bump is an acceleration nobody asked for)
    lash_rate_weight: 0.0003  # motor torque rate while near zero torque, where the drivetrain crosses
    lash_band_nm: 2.0     # its backlash (... this wide, N m): cross seldom and slowly (0: off)
    corr_max: 15.0        # never above safety.corr_max_nm
    delay_s: 0.11         # delay compensated: inverter 100 ms + frame transport (the drivetrain's take-up
                          # is in the lash-aware model; the rigid model's preset compensates 0.13)
    budget_ms: 5.0        # a slower solve is a failure: zero correction, warm start reset
    prepare: true         # the next step's Jacobian computed once the correction is sent, at this
                          # cycle's parameters one period on (false: all of the step after the inputs)
    prepare_iterations: 2 # Gauss-Newton steps the preparation takes first on that predicted problem
                          # (with prepare; the work of more iterations, the latency of `iterations`)
    compile: true         # generate and compile C (cached); interpreted without a compiler
    cache_dir: null       # cache of compiled functions (default: the user cache folder)
  model:                  # prediction-model parameters (nmpc/model.py: ModelParams), nominal vehicle
    halfshaft_stiffness: 3500.0  # > 0: the drivetrain's lash and twist in the prediction (eqs 19-26;
                          # 3500 fits the car's 6.7 Hz shuffle); 0: the rigid model of section 6.2
  envelope:               # tandem elliptical cams (eqs 1-4) used for the preview
    half_length_m: 0.29
    half_height_m: 0.14
    shape: 1.9
    cam_spacing_m: 0.08
    grid_m: 0.005

estimator:
  accel_cutoff_hz: 8.0    # low-pass cut-off of the front-left wheel acceleration
  process_noise: 30.0     # Kalman filter jerk noise density, (m/s^3)^2/Hz
  speed_noise: 0.02       # wheel-speed measurement noise, m/s

identification:          # powertrain pure delay and lag from the car's own CAN traffic (gateway/ident.py)
  enabled: false          # run the estimator on the live frames, send GW_Ident, follow the estimate
  adapt: true             # ... and let the NMPC's delay and lag follow a confident estimate
  state_file: null        # JSON file of the last estimate, read back at start-up (null = none)
  latency_s: 0.01         # compensated delay = identified pure delay + this bus/loop latency (the
                          # rigid model's preset adds the drivetrain's take-up: 0.03)
  delay_min_s: 0.06       # bounds of the compensated delay (the compiled maximum is delay_max_s)
  delay_max_s: 0.2
  lag_min_s: 0.05         # bounds of the prediction model's motor lag
  lag_max_s: 0.5
  rate_s_per_s: 0.01      # the compensated delay changes at most this fast
  lag_rate_pct_per_s: 10.0  # the lag changes at most this share of itself per second
  gate_delay_ci_s: 0.005  # followed only while the delay's 95 % half-width is within this
  gate_lag_ci_pct: 10.0   # ... and the lag's within this share of the lag
  min_events: 2           # ... and at least this many events are in the estimate
  max_events: 8           # the newest events combined
  change_nm: 2.0          # command change within change_span_s that marks excitation, N m
  change_span_s: 0.03
  min_step_nm: 4.0        # a window whose command moves less is rejected, N m
  pre_s: 0.05             # fit window: from this long before the first change
  post_s: 0.8             # ... to this long after the last one
  max_delay_s: 0.3        # search range of the pure delay
  min_lag_s: 0.01         # search range of the lag
  max_lag_s: 1.0
  max_rmse_ratio: 0.1     # an event whose fit error exceeds this share of its step is rejected
  max_window_s: 3.0       # a longer stretch of changes is fitted in windows of this length

mass_estimation:         # the car's total mass from the pull-away, for the NMPC's prediction (gateway/mass.py)
  enabled: true           # estimate it and let the prediction model follow (README)
  min_kg: 400.0           # bounds of the estimate
  max_kg: 800.0
  min_torque_nm: 20.0     # a sample counts while the reported motor torque is at least this ...
  steady_nm: 2.0          # ... and has stayed within this ...
  settle_s: 0.3           # ... for this long (the filtered acceleration has caught up)
  min_speed_m_s: 1.0      # ... above this speed
  min_samples: 100        # the controller follows once this many samples are in (one per period)
  forgetting_s: 60.0      # time constant of the exponential forgetting, in sample time
  step_pct: 3.0           # ... in steps of at least this share of the mass it predicts with
  cautious: true          # ... and never above controller.model's mass: a model heavier than the
                          # car it drives corrects more than the car takes (README)

plausibility:             # physical bounds on the frames without E2E protection (gateway/plausibility.py)
  enabled: true
  wheel_accel_max_rad_s2: 1000.0  # largest change of a wheel speed per second (scenarios: 199)
  wheel_spread_m_s: 1.0   # a wheel's ground speed off the median of the four by at most this ...
  wheel_spread_rel: 0.25  # ... plus this share of it (a 2.2 m turn; scenarios: 0.19 m/s in all)
  motor_speed_tol_rad_s: 5.0  # rear wheels' mean against motor speed / gear ratio, at the wheel ...
  motor_speed_tol_rel: 0.1    # ... plus this share of it (scenarios: 2.2 rad/s at pull-away)
  travel_rate_max_mm_s: 4000.0  # largest suspension travel speed (scenarios: 1490)
  imu_longitudinal_max_m_s2: 15.0  # |longitudinal acceleration| (scenarios: 3.0)
  imu_lateral_max_m_s2: 15.0       # |lateral acceleration| (scenarios: 0.07)
  imu_vertical_max_m_s2: 20.0      # |vertical specific force - 1 g| (scenarios: 6.2)
  gps_speed_tol_m_s: 2.0  # GPS speed against the front wheels' odometry (scenarios: 0.51)
  gps_position_tol_m: 1.0 # a coordinate moves between fixes by at most the odometry distance + this
  gps_time_tol_s: 0.5     # the logger's clocks advance by the receive interval within this
  speed_max_m_s: 40.0     # the fastest the car goes: bounds the GPS speed and moves without odometry

logging:
  level: info             # debug, info, warning, error
  rate_limit_s: 5.0       # a repeated log line is printed at most once per this interval
  trace: null             # record every frame to this file (.log, .asc, .blf, .mf4 by extension)
  trace_max_bytes: 0      # rotate the trace at this size (0 = never)

realtime:                 # the loop thread's real-time settings (README: "The prototyping box")
  policy: other           # fifo, rr or other (other: normal scheduling, the settings below unused)
  priority: 40            # fifo/rr priority of the loop (2-99); the receive thread runs one below
  cpus: []                # pin the loop and receive threads to these cores ([]: anywhere)
  lock_memory: false      # mlockall of current and future pages (no page faults in the loop)
  switch_interval_ms: 5.0 # interpreter switch interval: longest wait of the loop for the GIL

# Virtual CAN plant: nominal quadricycle (Renault Twizy 80 class, one occupant).
#
# Sources, cited per key:
#   [T]  approximate public Renault Twizy 80 figures (shared/notes/design.md, "Nominal
#        vehicle"): kerb ~474 kg + ~80 kg occupant, wheelbase 1.686 m, tracks ~1.09/1.08 m,
#        125/80 R13 front and 145/80 R13 rear, 57 N m peak motor, 9.23:1 reduction.
#   [S]  Stano et al. 2024 (shared/seed), Table 1 and Sections 3.2, 6.2: structure of the
#        model and the SUV values, here SCALED to a 554 kg quadricycle. The stiffness and
#        damping figures below are typical values chosen for this class of vehicle and
#        scaled from the seed, not measurements of a Twizy: treat them as plausible, not
#        identified.
#   [C]  values shared with the controller's prediction model (gateway/nmpc): keep them
#        equal so the default plant/model mismatch comes only from model structure.
#   [P]  Pacejka, Tyre and Vehicle Dynamics (3rd ed.), typical Magic Formula values.
#   [Z]  Schmeitz, A geometric enveloping model ... (tandem elliptical cams), as used by
#        the seed, Section 3.1, eqs 1-4.
#   [V]  Racelogic VBOX 3i user guide, standard CAN output.
#   [E]  engineering choice for the simulation (numerics, sensor models); stated as such.

mass:
  total_kg: 554.0            # [T][C] 474 kg kerb + 80 kg occupant
  unsprung_front_kg: 18.0    # [C] per corner; [S] 30 kg on a 2.7 t SUV, scaled down
  unsprung_rear_kg: 24.0     # [C] per corner (larger rear wheel and hub carrier)
  pitch_inertia_kgm2: 300.0  # [C] sprung mass about the lateral axis through the CG
  cg_height_m: 0.45          # [C]

geometry:
  wheelbase_m: 1.686         # [T][C]
  cg_to_front_m: 0.96        # [C] a; sprung CG taken equal to the total CG
  cg_to_rear_m: 0.726        # [C] b = wheelbase - a
  track_front_m: 1.094       # [T][C]
  track_rear_m: 1.080        # [T][C]

wheels:
  radius_front_m: 0.27       # [T][C] 125/80 R13 rolling radius
  radius_rear_m: 0.28        # [T][C] 145/80 R13 rolling radius
  spin_inertia_front_kgm2: 0.6   # [C] wheel, tyre, brake disc and hub
  spin_inertia_rear_kgm2: 0.8    # [C]

suspension:
  front:
    stiffness_n_m: 15000.0   # [C][S] wheel rate; ~1.8 Hz body mode with the tyre in series
    # Eq 7 (v = extension rate, rebound positive). Slope at v = 0:
    #   b1*c1/(1+d1^2) + b2*c2/(1+d2^2) = 800/1.09 + 266 = 1000 N s/m   [C] linear model
    # digressive: slope at 1 m/s ~ 450 N s/m; rebound saturates higher than compression
    # (d1 < 0). [S][E] fitted shape, not measured.
    damper: {b1: 400.0, c1: 2.0, d1: -0.3, b2: 1000.0, c2: 0.266, d2: 0.0}
    bushing_stiffness_n_m: 120000.0   # [C][S] longitudinal compliance of the arm bushings
    bushing_damping_ns_m: 600.0    # [C][S]
    anti_angle_deg: 0.0      # [E] no anti-dive/anti-lift geometry assumed at the front
  rear:
    stiffness_n_m: 20000.0   # [C][S]
    # slope at 0: 960/1.09 + 319.2 = 1200 N s/m [C]; same shape as the front
    damper: {b1: 480.0, c1: 2.0, d1: -0.3, b2: 1200.0, c2: 0.266, d2: 0.0}
    bushing_stiffness_n_m: 180000.0   # [C][S]
    bushing_damping_ns_m: 800.0    # [C][S]
    # [E] small anti-squat (eq 9): positive lifts the body while the hub pushes it forward
    anti_angle_deg: 3.0

tyre:
  radial_stiffness_front_n_m: 130000.0  # [C][S] eq 11 k_r
  radial_stiffness_rear_n_m: 150000.0   # [C][S]
  radial_damping_ns_m: 150.0            # [C][S] eq 11 c_r
  tangential_stiffness_n_m: 30000.0     # [C][S] eq 11 k_t
  tangential_damping_ns_m: 50.0         # [C][S] eq 11 c_t
  # Fx = Fz D sin(C atan(B k - E (B k - atan(B k)))), k = transient slip   [P]
  mf_b: 10.0
  mf_c: 1.9
  mf_d: 1.0
  mf_e: 0.97
  relaxation_length_m: 0.3    # [P][E] keeps the slip state non-stiff
  low_speed_m_s: 0.5          # [E] speed floor of the relaxation rate (standstill damping)
  contact_smoothing_n: 10.0   # [E] smooth max(0, F) of the radial force (wheel lift)

drivetrain:
  motor_inertia_kgm2: 0.03    # [C] rotor
  gear_ratio: 9.23            # [T][C] single reduction
  efficiency: 0.95            # [C]
  torque_min_nm: -30.0        # [C] motor torque limits
  torque_max_nm: 57.0         # [T][C]
  gear_case_inertia_kgm2: 0.05      # [E] gears + differential case, referred to the case
  side_gear_inertia_kgm2: 0.004     # [E] eq 26 J_s
  planet_inertia_kgm2: 0.002        # [E] eq 26 J_p
  planet_ratio: 1.6                 # [E] eq 26 i_p (side gear to planet)
  halfshaft_inertia_left_kgm2: 0.01   # [E] eq 26 J_hs; equal sides -> Delta J_hs = 0
  halfshaft_inertia_right_kgm2: 0.01
  halfshaft_stiffness_nm_rad: 6000.0  # [S] scaled; eq 21 k_hs, at the wheel
  halfshaft_damping_nms_rad: 20.0     # [S] scaled; eq 21 c_hs
  backlash_total_deg: 2.0       # [S] 2 alpha at the wheel (seed: 3.44 deg for '2 on-board')
  backlash_shape_per_rad: 2000.0  # [E] eq 22 a_d: ~1 mrad transition against alpha ~ 17 mrad

inverter:
  delay_s: 0.100          # [S] Section 6.2, ZEBRA tip-in validation: ~100 ms pure delay
  lag_s: 0.160            # [S] Section 6.2: first-order lag tau_m ~ 160 ms
  ready_speed_rad_s: 1.0  # [E] InverterState 'running' above this motor speed or with torque

resistance:
  air_density_kg_m3: 1.2    # [C]
  cda_m2: 0.90              # [C] Cd*A of a Twizy-like body
  rolling_f0: 0.012         # [C] eq 15 f_roll,0
  rolling_f2_s2_m2: 5.0e-6  # [C] eq 15 f_roll,2
  rolling_speed_eps_m_s: 0.05  # [E] tanh smoothing of the rolling moment sign at standstill
  gravity_m_s2: 9.81

envelope:
  half_length_m: 0.29   # [Z][E] a_c, of the order of the contact patch + cam of a 13" tyre
  half_height_m: 0.14   # [Z][E] b_c
  shape: 1.9            # [Z][E] c
  cam_spacing_m: 0.08   # [Z][E] l_s
  grid_m: 0.005         # [E] precomputation grid of the effective road

integration:
  step_s: 0.01          # [E] one compiled call advances 10 ms (the shortest DBC period)
  substeps: 10          # [E] 1 ms RK4 substeps
  compile: true         # [E] compile the step to C (gateway/common/casadi_build.py)

sensors:
  wheel_speed:
    teeth: 48                     # [E] ABS tone ring
    timer_resolution_s: 1.0e-6    # [E] edge timestamps of the capture timer
    edge_jitter_s: 2.0e-6         # [E] edge detection jitter (1 sigma)
    tooth_pitch_error_rel: 0.002  # [E] tone-ring pitch error (1 sigma, fixed per tooth)
    timeout_s: 0.2                # [E] no edge for this long -> speed reported 0
  suspension:
    noise_mm: 0.2                 # [E] wire potentiometer noise (1 sigma)
  imu:
    noise_m_s2: 0.02              # [E] accelerometer noise (1 sigma)
    pitch_gravity: true           # [E] the body-fixed sensor sees g*sin(pitch)
  gps:
    latency_s: 0.020              # [V][E] output latency of the logger
    position_noise_m: 0.01        # [V] RTK fixed, centimetre level (1 sigma, per axis)
    position_correlation_s: 1.0   # [E] Gauss-Markov correlation time of the RTK error
    speed_noise_m_s: 0.02         # [V][E]
    heading_noise_deg: 0.1        # [V][E] dual antenna
    satellites: 16
    solution_type: 4              # [V] RTK fixed
    position_quality: 100
    gps_week: 2300
    start_time_of_week_s: 302400.0  # [E] Wednesday 12:00 GPS time at simulation start
    leap_seconds: 18.0            # GPS - UTC

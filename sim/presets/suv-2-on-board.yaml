# Plant preset: the paper's four-wheel-drive SUV, '2 on-board' layout (Stano et al. 2024,
# Table 1 and Section 2.2; EVC1000 demonstrator). Offline studies only (sim/suv.py,
# `quadgw study paper-step`); the CAN plant stays the quadricycle's.
#
# Sources, cited per key:
#   [T1] the paper's Table 1 (this layout's column, and the common vehicle rows).
#   [S]  the paper's text: Section 2.1 (50:50 torque split), 4.1 (no pure delays in the
#        simulations), 5.4 (half-shaft stiffness range 5000-12500 N m/rad of production
#        cars; 7700 N m/rad in its variants A and B; J_eq ~1.4 kg m^2 for '4 on-board').
#   [E]  NOT in the paper: a plausible value for a ~2.8 t SUV, chosen here and stated as
#        an assumption (the paper's plant is a validated 15-DoF model with MF-Swift
#        tyres whose suspension, bushing and tyre data are not published).
#   [P]  Pacejka, Tyre and Vehicle Dynamics (3rd ed.), typical Magic Formula values.
#   [Z]  Schmeitz tandem elliptical cams (the paper's eqs 1-4), sized for a ~0.36 m tyre [E].
#   [Q]  unused by the offline study: copied from sim/plant_default.yaml so the file loads.

mass:
  total_kg: 2827.0          # [T1] m_b 2707 + 4 m_u 30.0 = 2827.0
  unsprung_front_kg: 30.0     # [T1] m_u,F
  unsprung_rear_kg: 30.0      # [T1] m_u,R
  pitch_inertia_kgm2: 4500.0  # [E] sprung mass about the lateral axis (~0.19 m L^2)
  cg_height_m: 0.631          # [T1] h_g

geometry:
  wheelbase_m: 2.928          # [T1] a + b
  cg_to_front_m: 1.473        # [T1] a
  cg_to_rear_m: 1.455         # [T1] b
  track_front_m: 1.65         # [E]
  track_rear_m: 1.65          # [E]

wheels:
  radius_front_m: 0.36        # [E] laden radius of a 20-inch SUV tyre (R_lad, R_roll)
  radius_rear_m: 0.36         # [E]
  spin_inertia_front_kgm2: 1.39   # [T1] J_u,y
  spin_inertia_rear_kgm2: 1.39    # [T1]

suspension:
  front:
    stiffness_n_m: 52000.0    # [E] wheel rate: ~1.3 Hz body mode with the tyre in series
    # Eq 7 (v = extension rate). Slope at v = 0: 1320*2/1.09 + 3300*0.266 = 3300 N s/m,
    # ~0.3 of critical on the body mode; the quadricycle's digressive shape, scaled [E].
    damper: {b1: 1320.0, c1: 2.0, d1: -0.3, b2: 3300.0, c2: 0.266, d2: 0.0}
    bushing_stiffness_n_m: 500000.0  # [E] longitudinal hub compliance 2 mm/kN: hub mode 13 Hz (in-wheel) to 18 Hz
    bushing_damping_ns_m: 1000.0     # [E]
    anti_angle_deg: 0.0       # [E] anti-properties of eq 9 not modelled (no data)
  rear:
    stiffness_n_m: 52000.0    # [E]
    damper: {b1: 1320.0, c1: 2.0, d1: -0.3, b2: 3300.0, c2: 0.266, d2: 0.0}
    bushing_stiffness_n_m: 500000.0  # [E]
    bushing_damping_ns_m: 1000.0     # [E]
    anti_angle_deg: 0.0       # [E]

tyre:
  radial_stiffness_front_n_m: 280000.0  # [E] eq 11 k_r of an SUV tyre
  radial_stiffness_rear_n_m: 280000.0   # [E]
  radial_damping_ns_m: 300.0            # [E] eq 11 c_r
  tangential_stiffness_n_m: 65000.0     # [E] eq 11 k_t (the quadricycle's ratio to k_r)
  tangential_damping_ns_m: 100.0        # [E] eq 11 c_t
  mf_b: 10.0                  # [P] Fx = Fz D sin(C atan(B k - E (B k - atan(B k))))
  mf_c: 1.9                   # [P]
  mf_d: 1.0                   # [P]
  mf_e: 0.97                  # [P]
  relaxation_length_m: 0.4    # [P][E] (MF-Swift in the paper)
  low_speed_m_s: 0.5          # [E] speed floor of the relaxation rate
  contact_smoothing_n: 10.0   # [E] smooth max(0, F) of the radial force

drivetrain:
  layout: 2-on-board            # sim/suv.py
  motor_inertia_kgm2: 0.086   # [T1] J_m, per axle
  gear_ratio: 8.0             # [T1] i_t
  efficiency: 0.96            # [T1] eta_t
  torque_min_nm: -400.0       # [T1] -T_m,max (symmetric limits assumed [E])
  torque_max_nm: 400.0        # [T1] T_m,max
  gear_case_inertia_kgm2: 0.10      # [E] gears + differential case, at the case (J_mgd)
  side_gear_inertia_kgm2: 0.01      # [E] eq 26 J_s
  planet_inertia_kgm2: 0.005        # [E] eq 26 J_p
  planet_ratio: 1.6                 # [E] eq 26 i_p
  halfshaft_inertia_left_kgm2: 0.02   # [E] eq 26 J_hs; equal sides -> Delta J_hs = 0
  halfshaft_inertia_right_kgm2: 0.02
  halfshaft_stiffness_nm_rad: 7700.0  # [S] k_hs (eq 21), each shaft, at the wheel
  halfshaft_damping_nms_rad: 30.0     # [E] c_hs (eq 21)
  backlash_total_deg: 3.44      # [T1] 2 alpha, referred to the wheels (with the differential)
  backlash_shape_per_rad: 2000.0  # [E] eq 22 a_d: ~1 mrad transition (alpha = 30 mrad)

inverter:
  delay_s: 0.0                # [S] Section 4.1: pure delays neglected in the simulations
  lag_s: 0.025                # [T1] EM time constant tau_m (eq 27)
  ready_speed_rad_s: 1.0      # [Q]

resistance:
  air_density_kg_m3: 1.2      # [E]
  cda_m2: 0.742               # [T1] C_d 0.28 x A_car 2.65 m^2
  rolling_f0: 0.010           # [E] eq 15 f_roll,0
  rolling_f2_s2_m2: 5.0e-6    # [E] eq 15 f_roll,2
  rolling_speed_eps_m_s: 0.05 # [E]
  gravity_m_s2: 9.81

envelope:
  half_length_m: 0.33         # [Z] a_c
  half_height_m: 0.16         # [Z] b_c
  shape: 1.9                  # [Z] c
  cam_spacing_m: 0.10         # [Z] l_s
  grid_m: 0.005               # [E]

integration:
  step_s: 0.001               # [E] the study sets the step to the controller period,
  substeps: 1                 # [E] in RK4 substeps of 1 ms
  compile: true

sensors:                      # [Q] the whole section
  wheel_speed: {teeth: 48, timer_resolution_s: 1.0e-6, edge_jitter_s: 2.0e-6,
                tooth_pitch_error_rel: 0.002, timeout_s: 0.2}
  suspension: {noise_mm: 0.2}
  imu: {noise_m_s2: 0.02, pitch_gravity: true}
  gps: {latency_s: 0.020, position_noise_m: 0.01, position_correlation_s: 1.0,
        speed_noise_m_s: 0.02, heading_noise_deg: 0.1, satellites: 16, solution_type: 4,
        position_quality: 100, gps_week: 2300, start_time_of_week_s: 302400.0,
        leap_seconds: 18.0}

# Model preset: the NMPC of the paper's SUV, 'In-wheel' layout (Stano et al. 2024).
# Used by `quadgw study paper-step` with the plant preset sim/presets/suv-in-wheel.yaml; the
# prediction model (nmpc/suv.py) takes its numbers from that plant preset.
#
# Real-time settings of Section 6.1 (the bold rows of Table 2): sampling time t_s =
# 0.003 s, N_h = 9 steps, 2 solver iteration(s), model discretisation t_s / 2. Preview
# t_p (Section 5.1): 0.025 s, held beyond (eq 44). No pure delay (Section 4.1).
# Weights: ours, the best of a small eq-49 grid (w1 = w2, each KPI relative to passive)
# over q_terminal, r_du, r_u on this plant; the paper tuned its own (not published).
plant: suv-in-wheel
preview_s: 0.025
backlash_shape_per_rad: 1000.0   # eq 22 a_d of the model (the plant's: 2000)
nmpc:
  steps: [0.003, 0.003, 0.003, 0.003, 0.003, 0.003, 0.003, 0.003, 0.003]
  substep: 0.0015
  iterations: 2
  loop_dt: 0.003
  delay_s: 0.0
  corr_max: 1500.0      # the motor's T_m,max (Table 1); eq 38 bounds request + correction
  q_acc: 1.0
  q_terminal: 1.0
  r_du: 1.0e-08
  r_u: 1.0e-07
  q_speed: 0.0

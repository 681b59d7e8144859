# The lash-aware NMPC with the twist observer: the prediction model carries the half-shaft
# twist and the backlash dead band (eqs 19-26), three Gauss-Newton iterations per cycle.
# Weights as packaged (q_speed 0) but r_du 5e-4, the compensated delay 0.11 s (the
# drivetrain's take-up, which the rigid model's 0.13 s stands for, is in this model) and
# the lash-zone term at 3e-4 (without it this model chatters across the lash on small
# bumps); the mass estimate on (cautious); the flank hold on (gateway/flank.py). On seven
# matrices, 147 cells (`quadgw study robustness --jobs 2 --config this-file --json`, and
# `--matrix` for the made-up ones): 8 harmed, against 13 without the flank hold and 17 for
# the packaged rigid controller; on the packaged matrix 1 harmed (-2.1 %), median 9.5 / 16.2 %
# (rms_acc_error / vdv) against 4 and 8.7 / 12.6 %; zebra-bump-late-enable 13.8 / 21.0 %
# against 20.8 / 26.0 % (README: "The flank hold"). quadgw run --config this-file.
controller:
  model:
    halfshaft_stiffness: 3500.0
  nmpc:
    delay_s: 0.11
    iterations: 3
    q_speed: 0.0
    r_du: 0.0005
    lash_rate_weight: 0.0003
  twist_gain: 0.5
  twist_gain_rate: 20.0
  flank_hold:
    enabled: true
mass_estimation:
  enabled: true

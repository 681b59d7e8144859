# The lash-aware NMPC with the twist observer: the prediction model carries the half-shaft
# twist and the backlash dead band (eqs 19-26), three Gauss-Newton iterations per cycle.
# Weights as packaged (q_speed 0) but r_du 5e-4 and the compensated delay 0.11 s (the
# drivetrain's take-up, which the rigid model's 0.13 s stands for, is in this model).
# On the robustness matrix (`quadgw study robustness --jobs 2 --config this-file --json`):
# no cell of 46 harmed, min -0.8 %, median 9.1 / 16.0 % (rms_acc_error / vdv), against 4
# harmed, min -3.1 %, median 8.7 / 12.6 % for the packaged rigid controller; but
# zebra-bump-late-enable only 14.0 / 20.8 % against 20.8 / 26.0 %, and on other matrices
# it harms cells the packaged controller does not (README: "Robust comfort control").
# quadgw run --config this-file.
controller:
  model:
    halfshaft_stiffness: 3500.0
  nmpc:
    delay_s: 0.11
    iterations: 3
    q_speed: 0.0
    r_du: 0.0005
    lash_rate_weight: 0.0   # the lash-aware model predicts the crossing itself
  twist_gain: 0.5
  twist_gain_rate: 20.0

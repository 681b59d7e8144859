# The lash-aware NMPC with the twist observer, the best of 20 training-only points of the
# robustness matrix (robust objective: mean reduction, heavy penalty on a harmed cell):
# 3 of 46 cells harmed against 13 with the former packaged rigid controller, but 17.2 % /
# 27.4 % on zebra-bump-late-enable against 27.7 % / 37.0 % (README: "Robustness").
# quadgw run --config this-file.
controller:
  model:
    halfshaft_stiffness: 3500.0
  nmpc:
    delay_s: 0.11
    iterations: 3
    q_speed: 300.0
    r_du: 0.001
    lash_rate_weight: 0.0   # as measured: the lash-aware model predicts the crossing itself
  twist_gain: 0.5
  twist_gain_rate: 20.0

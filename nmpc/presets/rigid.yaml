# The rigid-drivetrain NMPC of the paper's section 6.2, packaged until the lash-aware
# controller replaced it: no half-shaft twist or backlash in the prediction, so the
# drivetrain's take-up is in the compensated delay (0.13 s); one Gauss-Newton iteration,
# no advanced steps; the flank hold and the mass estimate off. Its weights were the best
# on the robustness matrix's training cells for this model. On eight matrices, 193 cells
# (`quadgw study robustness --jobs 2 --config this-file --json`, and `--matrix` for the
# made-up ones): 17 harmed, against 12 for the packaged controller; on the packaged matrix
# 4 harmed (-3.1 %), median 8.7 / 12.6 % (rms_acc_error / vdv); zebra-bump-late-enable
# 20.8 / 26.0 % (README: "The lash-aware controller, packaged"). quadgw run --config this-file.
controller:
  model:
    halfshaft_stiffness: 0.0
  nmpc:
    delay_s: 0.13
    iterations: 1
    prepare_iterations: 0
    r_du: 0.0003
    lash_rate_weight: 0.0001
  flank_hold:
    enabled: false
mass_estimation:
  enabled: false
identification:
  latency_s: 0.03

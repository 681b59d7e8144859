# The packaged lash-aware NMPC with all three of its Gauss-Newton iterations after the
# inputs instead of two of them in the preparation (`prepare_iterations` 0): the same
# prediction model (the half-shaft twist and the backlash dead band, eqs 19-26, with the
# twist observer), weights, flank hold and mass estimate. On eight matrices, 193 cells
# (`quadgw study robustness --jobs 2 --config this-file --json`, and `--matrix` for the
# made-up ones): 9 harmed, against 12 for the packaged controller and 17 for the rigid
# one (nmpc/presets/rigid.yaml); on the packaged matrix 1 harmed (-2.1 %), median 9.5 /
# 16.2 %; zebra-bump-late-enable 13.8 / 21.0 %. Its cost: about 0.4 ms more from the
# inputs to the torque frame (`quadgw bench latency --config this-file`; README: "The
# lash-aware controller, packaged"). quadgw run --config this-file.
controller:
  nmpc:
    iterations: 3
    prepare_iterations: 0

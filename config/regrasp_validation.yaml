# Validation of the regrasp models (paper 000, section V), used by `regrasp_report`.
validation:
  n_test: 1000          # the paper's hold-out size, used when there are > 2 x n_test trials
  test_fraction: 0.3    # otherwise this fraction is held out
  seed: 0               # hold-out split and fitting
  # Geometric baseline (V.A), mm: hand centre to platform edge when placing, cube side, and the
  # largest horizontal miss that still grasps.
  c_mm: 25.0
  w_mm: 50.0
  g_mm: 15.0
  # Bandwidth criterion of each classifier (KDEBayesClassifier.criterion): likelihood =
  # III.B's leave-one-out likelihood of each class density; posterior = leave-one-out
  # log-loss of P(grasped | s, a), with which the platform probabilities are calibrated
  # (docs/regrasp_evidence.md, "Platform calibration").
  hand_criterion: likelihood
  platform_criterion: posterior

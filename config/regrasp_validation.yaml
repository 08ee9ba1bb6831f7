# Validation of the regrasp models (paper 000, section V), used by `regrasp_report`.
validation:
  # The report tests on the campaign's sealed test set (regrasp.sealed): the trials whose seed's
  # SHA-256 falls below the test fraction the campaign recorded when it started (the runner's
  # sealed_test_fraction). test_fraction is that fraction for campaigns recorded before it.
  # n_test and test_fraction also size the benches' random hold-outs (validation.split): the
  # paper's 1000 test trials when there are > 2 x n_test trials, else this fraction.
  n_test: 1000
  test_fraction: 0.3
  seed: 0               # cross-validation folds and fitting
  # Geometric baseline (V.A), mm: hand centre to platform edge when placing (the runner's
  # place_d_mm, config/regrasp.yaml), cube side, and the largest horizontal miss that still
  # grasps (half the gripper's 80 mm opening less the cube).
  c_mm: 30.0
  w_mm: 50.0
  g_mm: 15.0
  # The data-driven classifiers (docs/regrasp_evidence.md, "Choosing the classifier"). The report
  # chooses each condition's variant by 5-fold cross-validation on the training trials
  # (validation.choose_classifier); these options are its fallback where a class has too few
  # training trials for the folds, and the model server's.
  # criterion (KDEBayesClassifier.criterion): likelihood = III.B's leave-one-out likelihood of
  # each class density; posterior = leave-one-out log-loss of P(grasped | s, a).
  # per_coordinate: one bandwidth per coordinate (false: III.B's h1 for D_s, h2 for D_a).
  # With anything but likelihood + false the report adds III.B's classifier as the column
  # "data-driven (III.B)".
  hand_criterion: posterior
  hand_per_coordinate: true
  platform_criterion: posterior
  platform_per_coordinate: true
  # A condition whose smaller class has fewer training trials than this gets per-coordinate
  # bandwidths only where their 5-fold cross-validated log-loss is below h1, h2's (twelve
  # bandwidths can overfit the leave-one-out criterion on few trials).
  per_coordinate_min_class_trials: 100

# The skilled demonstrator's search (expert_demonstrate --demonstrator skilled; read by
# box_grasping.cli, fields of box_grasping.skilled_demonstrator.SkilledConfig; docs/expert_grasping.md).
# Per distinct (box, face, side) of the 56-box protocol: n_candidates grasps (the scripted aim
# and n_candidates - 1 random ones) raced over n_perturbations robustness tests.
# Budget: measured 2026-12-22 12:26 UTC (load 15-19 on 2 cores, other cells running) on 6 items
# with 6 x 3: 62 tests + 5 demonstrations in 20.5 CPU s (262 wall s); 5 x 2 below keeps the
# 216 items near 7 CPU min, the ~20 min budget on this loaded machine.
skilled:
  n_candidates: 5            # grasps tried per (box, face, side); the first is the scripted aim
  n_perturbations: 2         # robustness tests per candidate (the same draws for all candidates)
  offset_fraction: 0.3       # TCP offset along the thumb axis, up to this fraction of the extent
  cross_fraction: 0.15       # ... and across the jaws, fraction of the jaw span
  depth_min_mm: 6.0          # TCP depth behind the face: from this ...
  depth_max_fraction: 0.8    # ... to this fraction of the box depth ...
  depth_cap_mm: 45.0         # ... at most this
  roll_max_rad: 0.3          # roll about the face normal, uniform in +-this
  aperture_margin_mm: [8.0, 40.0]  # jaw aperture = span + a margin drawn here (capped at the stroke)
  box_mm: 3.0                # robustness test: box position error (sd, mm)
  box_rad: 0.05              # ... box rotation error (sd, rad)
  aim_mm: 3.0                # ... hand aim error (sd, mm)
  aim_rad: 0.05              # ... hand aim rotation error (sd, rad)
  test_lift_m: 0.06          # test lift (shorter than the protocol's 150 mm in 5.5 s, for cost)
  test_lift_s: 1.5
  repetitions: 1             # demonstrations of the chosen grasp per (box, face, side)

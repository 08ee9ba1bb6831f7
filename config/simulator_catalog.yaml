# What the simulator baseline (regrasp_cell/regrasp/simulator_baseline.py, paper 000 V.B) knows
# of the cell: catalog and drawing values only, as the paper built its VREP model ("a 50mm cube
# with the same density and frictional properties as our real wooden cube"). Nothing here is
# read from the simulated world's generator (regrasp_cell/sim/randomization.py) or its scene
# defaults; the geometry of the platform and the table is the cell's calibration (the scene
# config the runner also uses). Written 2026-12-22, docs/reality_gap.md.
simulator_catalog:
  cube_size_m: 0.05             # paper 000, IV: "a 50mm wooden cube"
  # air-dry density of common hardwoods and softwoods spans about 400-800 kg/m3 (wood
  # handbooks, e.g. the USDA Wood Handbook's tables); the species is not given: the midpoint
  cube_density_kg_m3: 600.0
  # Coulomb coefficients of the contact pairs (dry, static): handbook tables give wood on metal
  # 0.2-0.6 and wood on wood 0.25-0.5. Paper 000's platform is metal; its finger pads' material
  # is not given (judgement: bare metal fingertips); the table top is taken as wood.
  cube_finger_friction: 0.4     # wood on metal, midpoint of 0.2-0.6
  cube_platform_friction: 0.4   # wood on metal, midpoint of 0.2-0.6
  cube_table_friction: 0.375    # wood on wood, midpoint of 0.25-0.5
  cube_spinning_friction: 0.0   # no catalog value: Bullet's default (no torsional friction)
  grip_force_N: 20.0            # the force the runner commands (gripper_driver default_force_N)

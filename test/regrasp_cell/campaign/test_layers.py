"""The campaign engine, the trial logic and their fakes are plain Python: no rclpy."""

from __future__ import annotations

import subprocess
import sys

PLAIN_MODULES = ("regrasp_cell.campaign", "regrasp_cell.regrasp.trials",
                 "regrasp_cell.testing.fake_ports", "regrasp_cell.testing.fake_world",
                 "haptic_explore.trials", "haptic_explore.records",
                 "regrasp_cell.testing.fake_haptic",
                 "box_grasping.trials", "box_grasping.records",
                 "regrasp_cell.testing.fake_expert",
                 "grasp_density.grasp_drop.trials", "regrasp_cell.testing.fake_grasp_drop")


def test_engine_trials_and_fakes_import_without_rclpy() -> None:
    code = ("import sys\n" + "".join(f"import {m}\n" for m in PLAIN_MODULES)
            + "loaded = sorted(m for m in sys.modules if m.split('.')[0] in "
              "('rclpy', 'regrasp_cell_interfaces'))\nprint(loaded)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert done.stdout.strip() == "[]"

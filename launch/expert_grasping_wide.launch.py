"""config/expert_grasping_wide.cell.yaml on a full ROS 2 install: one process per group, as
`cell expert_grasping_wide --processes` runs it."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cell_launch import cell_launch_description


def generate_launch_description():
    return cell_launch_description("expert_grasping_wide")

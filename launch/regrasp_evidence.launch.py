"""config/regrasp_evidence.cell.yaml (the regrasp cell with the declared reality gap) on a full
ROS 2 install: one process per group, as `cell regrasp_evidence --processes` runs it."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cell_launch import cell_launch_description


def generate_launch_description():
    return cell_launch_description("regrasp_evidence")

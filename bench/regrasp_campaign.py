"""Throughput of the whole regrasp cell: physics, cameras, ICP, ROS, recording (issue 4).

Runs `cell regrasp` (all nodes in one process, as the main job does) for a small campaign in a
temporary bag root and reads the recorded trials back. Figure: trials_per_s = trials / the sum
of their wall durations (start-up excluded), against the paper's robot, which took 40-60 s per
trial (anchor 1/50 trials/s). --quick runs 8 trials, the full run 60.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from regrasp_cell.bagio import read_campaign  # noqa: E402
from regrasp_cell.regrasp.dataset import TRIALS_TOPIC  # noqa: E402

PAPER_TRIALS_PER_S = 1 / 50.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--trials", type=int, default=None)
    parser.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="cell parameter override (repeatable), e.g. for an A/B of a lever")
    args = parser.parse_args()
    trials = args.trials or (8 if args.quick else 60)
    env = {**os.environ, "PYTHONPATH": str(REPO),
           "ROS_DOMAIN_ID": str(150 + os.getpid() % 80),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    with tempfile.TemporaryDirectory() as root:
        command = [str(Path(sys.executable).parent / "cell"), "regrasp"]
        for key, value in {
            "regrasp_runner.campaign": "bench", "regrasp_runner.trials": trials,
            "regrasp_runner.show_progress": "false", "bag_recorder.bag_root": root,
        }.items():
            command += ["--set", f"{key}={value}"]
        for override in args.set:
            command += ["--set", override]
        started = time.monotonic()
        done = subprocess.run(command, env=env, capture_output=True, text=True, cwd=REPO)
        total_s = time.monotonic() - started
        if done.returncode != 0:
            sys.exit(f"cell regrasp failed:\n{done.stderr[-3000:]}")
        read = read_campaign(Path(root) / "bench", topics=[TRIALS_TOPIC])
        records = [m.msg for t in read.trials for m in t.messages.get(TRIALS_TOPIC, [])]
    busy_s = sum(r.wall_duration_s for r in records)
    ours = len(records) / busy_s
    print(f"{len(records)} trials, {busy_s:.1f} s in trials, {total_s:.1f} s with start-up",
          file=sys.stderr)
    print(json.dumps({"figure": "trials_per_s", "ours": round(ours, 3),
                      "anchor": PAPER_TRIALS_PER_S, "unit": "trials/s",
                      "ratio": round(ours / PAPER_TRIALS_PER_S, 1),
                      "anchor_name": "paper 000's robot, 40-60 s per trial"}))
    print(json.dumps({"figure": "campaign_wall_s", "ours": round(total_s, 1), "anchor": None,
                      "unit": "s", "ratio": None, "trials": len(records)}))


if __name__ == "__main__":
    main()

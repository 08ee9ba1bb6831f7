"""Sharded campaigns (issue 20): what `cell regrasp --shards` gains, costs, and where the head
becomes the limit.

Figures (all from runs of this command, on this machine, in one run):
- `shard_speedup_2`: trials per wall second of `--shards 2` over one plain `cell regrasp`;
  anchor: two plain cells started by hand on two domains, each with half the trials (what a user
  does without shards), over the same plain cell.
- `ray_one_shard_wall_s` and `shard_overhead_pct`: a one-shard Ray campaign against the plain
  cell with the same trials (Ray's start and the bag transfer are the overhead).
- `head_intake_ms_per_trial`: the head's serial work per trial (a finished bag written, synced
  and indexed by the TrialIntake), timed on the bags of the 2-shard run; with the bag size it
  bounds the campaign at `head_limit_trials_per_s`.
- `ray_start_stop_s`: a local Ray started, one task run and stopped (the fixed part of the
  overhead: a long campaign pays it once).
- `projected_trials_per_s_{8,64,512}`: min(cores x the per-shard rate x the 2-shard efficiency,
  the head's limit): what a cluster of that many cores would record; the per-shard rate is the
  one-shard campaign's trials over the wall seconds its trials took (start-up excluded).
Every run's wall time includes the cell's start-up, as a user's command would. --quick runs 2
trials per campaign, the full run 24.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from regrasp_cell.bagio import read_campaign  # noqa: E402
from regrasp_cell.bagio.campaign import campaign_index  # noqa: E402
from regrasp_cell.regrasp.dataset import TRIALS_TOPIC  # noqa: E402
from regrasp_cell.ros.domains import lease_domain  # noqa: E402
from regrasp_cell.shards.intake import TrialIntake  # noqa: E402
from regrasp_cell.shards.plan import ShardPlan, settle_plan  # noqa: E402

CELL = str(Path(sys.executable).parent / "cell")
PROJECTED_CORES = (8, 64, 512)


def cell_command(root: Path, campaign: str, trials: int, *extra: str) -> list[str]:
    command = [CELL, "regrasp", *extra]
    for key, value in {"regrasp_runner.campaign": campaign, "regrasp_runner.trials": trials,
                       "regrasp_runner.show_progress": "false",
                       "bag_recorder.bag_root": root}.items():
        command += ["--set", f"{key}={value}"]
    return command


def timed(commands: list[list[str]], envs: list[dict[str, str]]) -> float:
    """Wall seconds until every command (started together) has ended; exits on a failure."""
    started = time.monotonic()
    running = [subprocess.Popen(c, env=e, cwd=REPO, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
               for c, e in zip(commands, envs, strict=True)]
    for process in running:
        _, err = process.communicate()
        if process.returncode != 0:
            sys.exit(f"{' '.join(process.args[:3])} failed:\n{err[-3000:]}")
    return time.monotonic() - started


def intake_cost(folder: Path, scratch: Path) -> tuple[float, float]:
    """(seconds per trial, bytes per trial) of the head re-importing the campaign's bags."""
    index, _ = campaign_index(folder)
    plan = settle_plan(scratch / "c", ShardPlan.new("regrasp", "c", 0, 1))
    intake = TrialIntake(scratch / "c", plan)
    payloads = [(asdict(r), {f.name: f.read_bytes() for f in (shard / r.bag).iterdir()})
                for shard, r in index.values()]
    started = time.perf_counter()
    for record, files in payloads:
        intake.put(0, record, files)
    elapsed = time.perf_counter() - started
    size = sum(len(b) for _, files in payloads for b in files.values())
    return elapsed / len(payloads), size / len(payloads)


RAY_START_STOP = (
    "import logging, ray\n"
    "ray.init(log_to_driver=False, logging_level=logging.WARNING)\n"
    "ray.get(ray.remote(lambda: 0).remote())\n"
    "ray.shutdown()\n")


def busy_rate(folder: Path) -> float:
    """Trials per wall second spent in trials (their recorded wall durations)."""
    records = [t.first(TRIALS_TOPIC) for t in read_campaign(folder, [TRIALS_TOPIC]).trials]
    return len(records) / sum(r.wall_duration_s for r in records)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--trials", type=int, default=None)
    args = parser.parse_args()
    trials = args.trials or (2 if args.quick else 24)
    base = {**os.environ, "PYTHONPATH": str(REPO), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    with tempfile.TemporaryDirectory() as scratch_dir:
        scratch = Path(scratch_dir)
        leases = [lease_domain(), lease_domain()]
        envs = [{**base, **lease.environment()} for lease in leases]
        try:
            plain = timed([cell_command(scratch, "plain", trials)], envs[:1])
            by_hand = timed([cell_command(scratch / "hand_a", "hand", (trials + 1) // 2),
                             cell_command(scratch / "hand_b", "hand", trials // 2)], envs)
        finally:
            for lease in leases:
                lease.release()
        ray_env = {**base, "REGRASP_CELL_SHARD_STAGING": str(scratch / "staging")}
        one = timed([cell_command(scratch, "one", trials, "--shards", "1")], [ray_env])
        two = timed([cell_command(scratch, "two", trials, "--shards", "2")], [ray_env])
        ray_fixed = timed([[sys.executable, "-c", RAY_START_STOP]], [ray_env])
        intake_s, bag_bytes = intake_cost(scratch / "two", scratch / "intake")
        per_shard = busy_rate(scratch / "one")
        shutil.rmtree(scratch / "staging", ignore_errors=True)
    rate = {name: trials / wall for name, wall in
            (("plain", plain), ("by_hand", by_hand), ("one", one), ("two", two))}
    speedup, anchor = rate["two"] / rate["plain"], rate["by_hand"] / rate["plain"]
    efficiency = speedup / 2
    head_limit = 1.0 / intake_s
    print(f"{trials} trials each: plain {plain:.1f} s, two by hand {by_hand:.1f} s, "
          f"1 shard {one:.1f} s, 2 shards {two:.1f} s; intake {intake_s * 1e3:.1f} ms and "
          f"{bag_bytes / 1e6:.2f} MB per trial; Ray start and stop {ray_fixed:.1f} s; load "
          f"{os.getloadavg()[0]:.1f}", file=sys.stderr)
    figures = [
        {"figure": "shard_speedup_2", "ours": round(speedup, 3), "anchor": round(anchor, 3),
         "unit": "x one plain cell", "ratio": round(speedup / anchor, 3),
         "anchor_name": "two plain cells started by hand, half the trials each (ideal: 2.0)"},
        {"figure": "ray_one_shard_wall_s", "ours": round(one, 2), "anchor": round(plain, 2),
         "unit": "s", "ratio": round(plain / one, 3), "anchor_name": "the plain cell"},
        {"figure": "shard_overhead_pct", "ours": round(100 * (one - plain) / plain, 1),
         "anchor": None, "unit": "%", "ratio": None},
        {"figure": "ray_start_stop_s", "ours": round(ray_fixed, 2), "anchor": None,
         "unit": "s", "ratio": None},
        {"figure": "head_intake_ms_per_trial", "ours": round(intake_s * 1e3, 2),
         "anchor": None, "unit": "ms", "ratio": None,
         "bag_mb_per_trial": round(bag_bytes / 1e6, 3)},
        {"figure": "head_limit_trials_per_s", "ours": round(head_limit, 1), "anchor": None,
         "unit": "trials/s", "ratio": None},
    ]
    figures.append({"figure": "per_shard_trials_per_s", "ours": round(per_shard, 3),
                    "anchor": None, "unit": "trials/s", "ratio": None})
    for cores in PROJECTED_CORES:
        projected = min(cores * per_shard * efficiency, head_limit)
        figures.append({"figure": f"projected_trials_per_s_{cores}", "ours": round(projected, 2),
                        "anchor": None, "unit": "trials/s", "ratio": None,
                        "head_bound": projected == head_limit})
    for figure in figures:
        print(json.dumps(figure))


if __name__ == "__main__":
    main()

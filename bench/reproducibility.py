"""Reproducibility of a regrasp campaign under CPU load: the same seed and configuration, run
once on an idle machine and once beside CPU busy-loops, must record the same trials.

Runs `cell regrasp` (all nodes in one process, as the main job does) twice, each in its own
temporary bag root, on a DDS domain leased for it (`regrasp_cell.ros.domains`): first idle,
then with `--load` busy-loop processes started by this bench (bounded in time, killed at the
end, also on error). The two campaigns
are compared record by record: outcome, condition, grasped, s, a, s' (to `--tol-m` in the
positions, mm coordinates, and `--tol-rad` in the angles), and the simulated start and end of
each trial (the world's clock counts physics steps, so a difference there is a difference in
the number of steps, which shows where two runs begin to diverge).

Figures (no anchor): `reproducible_trials` (fraction of trials with the same record in both
runs), `max_s_next_diff_mm` (largest |difference| of the position coordinates of s' over the
trials both runs measured it) and `same_sim_time_trials` (fraction of trials that started and
ended at the same simulated time, i.e. after the same number of physics steps). Each
difference is printed on stderr, and the first diverging trial is named. --quick runs 4
trials, the full run 30.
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
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from regrasp_cell.bagio import read_campaign  # noqa: E402
from regrasp_cell.bagio.campaign import read_index  # noqa: E402
from regrasp_cell.regrasp.dataset import TRIALS_TOPIC  # noqa: E402
from regrasp_cell.ros.domains import DomainLease, lease_domain  # noqa: E402

CAMPAIGN = "reproducibility"
BUSY_LOOP = "import time\nend = time.monotonic() + {bound}\nwhile time.monotonic() < end: pass\n"
"""A CPU busy-loop that ends by itself after `bound` wall seconds (should this bench die
without killing it)."""
ANGLE = np.array([False, False, True])
"""Which coordinates of s, a and s' are angles (rad); the others are mm."""


@dataclass(frozen=True)
class Trial:
    """What a run recorded of one trial, as compared between the runs."""

    trial_id: int
    outcome: str
    condition: int
    grasped: bool
    s: np.ndarray
    a: np.ndarray
    s_next: np.ndarray
    start_ns: int
    end_ns: int


def run_campaign(root: Path, trials: int, lease: DomainLease, overrides: list[str]) -> float:
    """Run the campaign into `root` on the leased DDS domain; returns its wall seconds."""
    env = {**os.environ, "PYTHONPATH": str(REPO), **lease.environment(),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    command = [str(Path(sys.executable).parent / "cell"), "regrasp"]
    for key, value in {
        "regrasp_runner.campaign": CAMPAIGN, "regrasp_runner.trials": trials,
        "regrasp_runner.show_progress": "false", "bag_recorder.bag_root": str(root),
    }.items():
        command += ["--set", f"{key}={value}"]
    for override in overrides:
        command += ["--set", override]
    started = time.monotonic()
    done = subprocess.run(command, env=env, capture_output=True, text=True, cwd=REPO)
    if done.returncode != 0:
        raise RuntimeError(f"cell regrasp failed:\n{done.stderr[-3000:]}")
    return time.monotonic() - started


def read_trials(root: Path) -> dict[int, Trial]:
    """The recorded trials of the campaign under `root`, by trial id."""
    read = read_campaign(root / CAMPAIGN, topics=[TRIALS_TOPIC])
    index, _ = read_index(root / CAMPAIGN)
    trials = {}
    for trial in read.trials:
        record = trial.first(TRIALS_TOPIC)
        if record is None:
            continue
        entry = index[trial.trial_id]
        trials[trial.trial_id] = Trial(
            trial.trial_id, str(record.outcome), int(record.condition), bool(record.grasped),
            np.asarray(record.s, float), np.asarray(record.a, float),
            np.asarray(record.s_next, float), entry.start_ns, entry.end_ns)
    return trials


def differences(one: Trial, other: Trial, tol: np.ndarray) -> list[str]:
    """What differs between two records of a trial (empty: identical within `tol`)."""
    found = [f"{name} {getattr(one, name)!r} != {getattr(other, name)!r}"
             for name in ("outcome", "condition", "grasped")
             if getattr(one, name) != getattr(other, name)]
    for name in ("s", "a", "s_next"):
        x, y = getattr(one, name), getattr(other, name)
        same_nan = np.isnan(x) == np.isnan(y)
        close = np.where(np.isnan(x) | np.isnan(y), same_nan, np.abs(x - y) <= tol)
        if not np.all(close):
            found.append(f"{name} {np.round(x, 6).tolist()} != {np.round(y, 6).tolist()}")
    return found


@dataclass
class Comparison:
    """How two runs of one campaign compare, trial by trial."""

    trials: int = 0
    identical: int = 0
    same_sim_time: int = 0
    max_s_next_diff_mm: float = 0.0
    first_divergence: int | None = None


def compare(idle: dict[int, Trial], loaded: dict[int, Trial], tol: np.ndarray) -> Comparison:
    """Compare the runs record by record; each difference is printed on stderr."""
    ids = sorted(set(idle) | set(loaded))
    report = Comparison(trials=len(ids))
    for trial_id in ids:
        if trial_id not in idle or trial_id not in loaded:
            found = ["recorded in one run only"]
        else:
            one, other = idle[trial_id], loaded[trial_id]
            found = differences(one, other, tol)
            report.identical += not found
            both = ~np.isnan(one.s_next) & ~np.isnan(other.s_next) & ~ANGLE
            if np.any(both):
                report.max_s_next_diff_mm = max(
                    report.max_s_next_diff_mm,
                    float(np.max(np.abs(one.s_next - other.s_next)[both])))
            if (one.start_ns, one.end_ns) == (other.start_ns, other.end_ns):
                report.same_sim_time += 1
            else:
                found.append(f"sim start {one.start_ns} / {other.start_ns} ns, end "
                             f"{one.end_ns} / {other.end_ns} ns")
        if found:
            print(f"trial {trial_id}: {'; '.join(found)}", file=sys.stderr)
            if report.first_divergence is None:
                report.first_divergence = trial_id
    return report


def start_busy_loops(count: int, bound_s: float) -> list[subprocess.Popen]:
    """`count` CPU busy-loop processes, each ending by itself after `bound_s` wall seconds."""
    return [subprocess.Popen([sys.executable, "-c", BUSY_LOOP.format(bound=bound_s)])
            for _ in range(count)]


def stop(processes: list[subprocess.Popen]) -> None:
    """Kill the busy-loops this bench started (by their process objects) and reap them."""
    for process in processes:
        process.kill()
        process.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="4 trials instead of 30")
    parser.add_argument("--trials", type=int, default=None, help="campaign size")
    parser.add_argument("--load", type=int, default=2, help="CPU busy-loops in the loaded run")
    parser.add_argument("--load-bound-s", type=float, default=1800.0,
                        help="wall seconds after which a busy-loop ends by itself")
    parser.add_argument("--tol-m", type=float, default=1e-6,
                        help="largest difference of a position coordinate that counts as equal")
    parser.add_argument("--tol-rad", type=float, default=1e-6,
                        help="largest difference of an angle that counts as equal")
    parser.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="cell parameter override for both runs (repeatable)")
    parser.add_argument("--keep", type=Path, default=None,
                        help="copy both runs' bag roots here (idle/, loaded/) for a closer look")
    args = parser.parse_args()
    trials = args.trials or (4 if args.quick else 30)
    tol = np.where(ANGLE, args.tol_rad, args.tol_m * 1e3)
    lease = lease_domain()  # one domain of its own on this host, for both runs in turn
    with tempfile.TemporaryDirectory() as tmp:
        roots = {"idle": Path(tmp) / "idle", "loaded": Path(tmp) / "loaded"}
        walls = {"idle": run_campaign(roots["idle"], trials, lease, args.set)}
        loops = start_busy_loops(args.load, args.load_bound_s)
        try:
            walls["loaded"] = run_campaign(roots["loaded"], trials, lease, args.set)
        finally:
            stop(loops)
            lease.release()
        runs = {name: read_trials(root) for name, root in roots.items()}
        if args.keep is not None:
            for name, root in roots.items():
                shutil.copytree(root, args.keep / name, dirs_exist_ok=True)
    report = compare(runs["idle"], runs["loaded"], tol)
    print(f"{report.trials} trials; first divergence: {report.first_divergence}; wall s idle "
          f"{walls['idle']:.1f}, loaded {walls['loaded']:.1f}", file=sys.stderr)
    for figure, value, unit in (
        ("reproducible_trials", report.identical / report.trials, "fraction"),
        ("max_s_next_diff_mm", report.max_s_next_diff_mm, "mm"),
        ("same_sim_time_trials", report.same_sim_time / report.trials, "fraction"),
    ):
        print(json.dumps({"figure": figure, "ours": round(value, 6), "anchor": None,
                          "unit": unit, "ratio": None, "trials": report.trials}))

if __name__ == "__main__":
    main()

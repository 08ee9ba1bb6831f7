"""`expert_demonstrate`: the Sec. III protocol in simulation, then the Sec. II-B tree and its MSE.

Runs the scripted demonstrator (`box_grasping.sim_demonstrator`) or, with `--demonstrator
skilled`, the searching one (`box_grasping.skilled_demonstrator`, its budget and robustness
test in the `skilled` section of `--config`) over the protocol (56 boxes, 216 grasps x
repetitions), writes the kept demonstrations (`demonstrations.json`, the format of
real ones, source "synthetic_sim"), every attempt (`attempts.jsonl`), the tree fitted on them
(`expert_tree.npz`, what box_grasp_planner loads) and `summary.json` with the counts and the
hold-out MSE (whole boxes held out).  With `--demos FILE` it skips the simulation and trains on
demonstrations from any source (e.g. the ones `expert_demos_from_bags` converted from mocap bags).
"""

from __future__ import annotations

import argparse
import enum
import json
import time
from collections import Counter
from dataclasses import asdict
from pathlib import Path

import yaml
from tqdm import tqdm

from box_grasping.demonstrations import (
    Demonstration,
    load_demonstrations,
    protocol,
    save_demonstrations,
)
from box_grasping.expert_tree import ExpertTree, holdout_mse
from box_grasping.sim_demonstrator import DemonstratorConfig, SimDemonstrator
from box_grasping.skilled_demonstrator import SkilledConfig, SkilledDemonstrator
from regrasp_cell.sim.hands import HandKind


class DemonstratorKind(enum.StrEnum):
    """Which operator plays the protocol."""

    SCRIPTED = "scripted"
    SKILLED = "skilled"


def _skilled_config(path: Path, seed: int) -> SkilledConfig:
    """The `skilled` section of the yaml at `path`, with the run's seed."""
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except OSError as error:
        raise SystemExit(f"--config: cannot read {path}: {error}") from error
    section = data.get("skilled")
    if not isinstance(section, dict):
        raise SystemExit(f"--config: {path} has no 'skilled' mapping")
    try:
        return SkilledConfig.from_dict({**section, "seed": seed})
    except (TypeError, ValueError) as error:
        raise SystemExit(f"--config {path}: {error}") from error


def every_kth_grasp(demos: list[Demonstration], every: int) -> list[Demonstration]:
    """The demonstrations of the grasps `protocol(1)[::every]` names (box, face, side), so a
    tree on another demonstrator's file sees the same grasps as a run with that `--every`."""
    keys = {(tuple(s.box_dims_mm), s.face, s.side) for s in protocol(1)[::every]}
    return [d for d in demos
            if (tuple(round(1000 * v) for v in d.box_dims_m), d.face, d.side) in keys]


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="expert_demonstrate", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("bags/models/expert"),
                    help="output folder (default bags/models/expert)")
    ap.add_argument("--demos", type=Path, default=None,
                    help="train on this demonstrations JSON instead of simulating")
    ap.add_argument("--repetitions", type=int, default=3, help="repetitions per grasp (3)")
    ap.add_argument("--every", type=int, default=1,
                    help="simulate every k-th protocol item only (quick runs; default 1 = all); "
                    "with --demos: keep the demonstrations of every k-th protocol grasp, the "
                    "grasps a skilled run with the same --every searched")
    ap.add_argument("--max-attempts", type=int, default=DemonstratorConfig.max_attempts,
                    help="attempts per protocol item before it is given up")
    ap.add_argument("--seed", type=int, default=0, help="seed of the operator's noise")
    ap.add_argument("--demonstrator", default=str(DemonstratorKind.SCRIPTED),
                    choices=[str(k) for k in DemonstratorKind],
                    help="scripted (aim at the face centre) or skilled (search, then the best)")
    ap.add_argument("--config", type=Path, default=Path("config/expert_demonstrator.yaml"),
                    help="the skilled demonstrator's search budget and robustness test")
    ap.add_argument("--hand", default=DemonstratorConfig.hand, choices=[str(k) for k in HandKind],
                    help="the demonstrated hand (regrasp_cell.sim.hands; default panda)")
    ap.add_argument("--holdout-fraction", type=float, default=0.25,
                    help="fraction of boxes held out for the MSE (0.25)")
    ap.add_argument("--max-depth", type=int, default=8, help="tree depth (paper: 8)")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    summary: dict = {}
    t0 = time.perf_counter()
    if args.every < 1:
        raise SystemExit("--every must be >= 1")
    if args.demos is not None:
        demos = load_demonstrations(args.demos)
        summary["demonstrations_from"] = str(args.demos)
        if args.every > 1:
            demos = every_kth_grasp(demos, args.every)
            summary["every"] = args.every
    else:
        cfg = DemonstratorConfig(max_attempts=args.max_attempts, seed=args.seed, hand=args.hand)
        # the skilled operator searches each distinct grasp once and repeats it as configured
        skilled_run = args.demonstrator == DemonstratorKind.SKILLED
        specs = protocol(1 if skilled_run else args.repetitions)[::args.every]
        demos, log = [], []
        with SimDemonstrator(cfg) as sim:
            if skilled_run:
                skilled = SkilledDemonstrator(sim, _skilled_config(args.config, args.seed))
                n_keys = len({(s.box_dims_mm, s.face, s.side) for s in specs})
                with tqdm(total=n_keys, desc="searched grasps", unit="grasp") as bar:
                    demos, log = skilled.run(specs, bar.update)
                summary["skilled"] = skilled.summary()
                with (args.out / "searches.jsonl").open("w") as handle:
                    for record in skilled.searches:
                        handle.write(json.dumps(asdict(record)) + "\n")
            else:
                for spec in tqdm(specs, desc="demonstrations", unit="item"):
                    kept, entries = sim.run([spec])
                    demos += kept
                    log += entries
        with (args.out / "attempts.jsonl").open("w") as handle:
            for entry in log:
                handle.write(json.dumps(asdict(entry)) + "\n")
        kept_specs = {(d.box_dims_m, d.face, d.side, d.repetition) for d in demos}
        summary.update(
            source="synthetic_sim", demonstrator=args.demonstrator, config=asdict(cfg),
            n_protocol_items=len(specs),
            n_attempts=len(log), n_kept=len(demos),
            n_items_given_up=len(specs) - len(kept_specs),
            failure_reasons=dict(Counter(e.reason.split(" (")[0] for e in log if not e.success)),
            simulated_steps=sim.steps,
        )
        save_demonstrations(args.out / "demonstrations.json", demos)
    tree = ExpertTree(max_depth=args.max_depth).fit_demonstrations(demos)
    tree.save(args.out / "expert_tree.npz")
    summary["holdout"] = holdout_mse(demos, test_fraction=args.holdout_fraction, seed=args.seed,
                                     max_depth=args.max_depth)
    summary["tree"] = {"depth": tree.depth_, "n_train": tree.n_train_}
    summary["wall_s"] = time.perf_counter() - t0
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    h = summary["holdout"]
    print(f"{len(demos)} demonstrations; tree depth {tree.depth_}; hold-out MSE (6-D) "
          f"{h['mse_6d']:.3f} vs constant {h['baseline_mse_6d']:.3f} (position "
          f"{h['mse_position_mm2']:.2f} mm^2, rotation {h['mse_rotation_rad2']:.4f} rad^2); "
          f"written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

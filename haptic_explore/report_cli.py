"""`haptic_report CAMPAIGN [CAMPAIGN ...]`: Tables 1-5 and Figs. 3 and 5 of paper 003 from
recorded protocol campaigns (bags/<campaign>/, one bag per run), written to the first
campaign's report/ folder (or --out). Several campaigns are pooled: the protocol split into
shards (for instance one per object) that ran side by side.

With ``--run`` it first runs (or resumes) each campaign in turn: ``cell haptic`` with the
campaign name and the ``--set`` overrides, so ``haptic_report haptic --run`` is the whole
protocol and report.

Reads /haptic/runs, /haptic/probes and /haptic/lifts from the bags with regrasp_cell.bagio (no
ROS needed); a run without a HapticRunResult (a bag cut short) is reported as skipped.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from regrasp_cell.bagio import campaign_folder, read_campaign

from .report import ProbeRecord, RunRecord, write_report

TOPICS = ("/haptic/runs", "/haptic/probes", "/haptic/lifts")


def _arr(values: Any) -> np.ndarray:
    return np.asarray(list(values), dtype=float)


def runs_from_campaign(folder: Path | str) -> tuple[list[RunRecord], list[str]]:
    """The campaign's run records and notes on what was skipped."""
    campaign = read_campaign(folder, TOPICS)
    notes = list(campaign.skipped)
    runs = []
    for trial in campaign.trials:
        result = trial.first("/haptic/runs")
        if result is None:
            notes.append(f"trial {trial.trial_id}: no /haptic/runs record (skipped)")
            continue
        probes = sorted((m.msg for m in trial.messages.get("/haptic/probes", [])),
                        key=lambda p: p.probe)
        lifts = sorted((m.msg for m in trial.messages.get("/haptic/lifts", [])),
                       key=lambda lift: lift.lift)
        runs.append(RunRecord(
            trial_id=int(result.trial_id), object=result.object, method=result.method,
            run=int(result.run), best_x=_arr(result.best_x), best_world=_arr(result.best_world),
            best_observed=float(result.best_observed),
            lift_outcomes=[int(lift.outcome) for lift in lifts],
            probes=[ProbeRecord(int(p.probe), _arr(p.x),
                                np.array([p.hand_position.x, p.hand_position.y]),
                                float(p.q_v), _arr(p.best_x)) for p in probes],
            outcome=result.outcome))
    return runs, notes


def pooled_runs(folders: list[Path]) -> tuple[list[RunRecord], list[str]]:
    """The runs of several shards of one protocol; ValueError when two shards hold the same
    (object, method, run), which would count it twice."""
    runs: list[RunRecord] = []
    notes: list[str] = []
    where: dict[tuple[str, str, int], str] = {}
    for folder in folders:
        found, skipped = runs_from_campaign(folder)
        for r in found:
            key = (r.object, r.method, r.run)
            if key in where:
                raise ValueError(f"{where[key]} and {folder.name} both hold run {r.run} of "
                                 f"{r.method} on {r.object}: not shards of one protocol")
            where[key] = folder.name
        runs += found
        notes += [f"{folder.name}: {note}" for note in skipped] if len(folders) > 1 else skipped
    return runs, notes


def _campaign_folder(name: str, bag_root: str) -> Path | None:
    folder = Path(name)
    if not folder.is_dir():
        try:
            folder = campaign_folder(bag_root, name)
        except ValueError:
            return None
    return folder if folder.is_dir() else None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="haptic_report", description=__doc__.split("\n")[0])
    parser.add_argument("campaign", nargs="+",
                        help="campaign name(s) (under --bag-root) or folder(s), pooled")
    parser.add_argument("--bag-root", default="bags", help="folder of the campaign folders")
    parser.add_argument("--out", default="", help="output folder (default <first>/report)")
    parser.add_argument("--run", action="store_true",
                        help="first run (or resume) each campaign with `cell haptic`")
    parser.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="with --run: a parameter override for the cell (repeatable)")
    args = parser.parse_args(argv)
    if args.run:
        cell = shutil.which("cell") or str(Path(sys.executable).parent / "cell")
        for campaign in args.campaign:
            command = [cell, "haptic", "--set", f"haptic_runner.campaign={campaign}",
                       "--set", f"bag_recorder.bag_root={args.bag_root}"]
            for item in args.set:
                command += ["--set", item]
            done = subprocess.run(command, check=False)
            if done.returncode != 0:
                print(f"error: the cell of {campaign} ended with exit code {done.returncode}",
                      file=sys.stderr)
                return done.returncode
    folders = []
    for campaign in args.campaign:
        folder = _campaign_folder(campaign, args.bag_root)
        if folder is None:
            print(f"error: no campaign folder {campaign!r} (nor under {args.bag_root})",
                  file=sys.stderr)
            return 2
        folders.append(folder)
    try:
        runs, notes = pooled_runs(folders)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if not runs:
        print(f"error: {', '.join(map(str, folders))} hold no recorded haptic runs",
              file=sys.stderr)
        return 1
    title = "Campaign" + ("s " if len(folders) > 1 else " ") + ", ".join(f.name for f in folders)
    out = write_report(runs, Path(args.out) if args.out else folders[0] / "report",
                       title=title, notes=notes)
    print(out.read_text())
    print(f"written: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

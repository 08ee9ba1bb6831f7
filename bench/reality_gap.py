"""The reality gap measured: the catalog simulator baseline against the world on the same (s, a).

Reads the in-hand trials of recorded campaigns (the gap world: config/regrasp_evidence.cell.yaml;
or the default world, for comparison) and replays each (s, a):

- perception: the measured s and s' against the simulator's ground truth (distance in x, y, mm),
  against paper 000's "accuracies on the order of 5mm" (IV);
- baseline: regrasp_cell.regrasp.simulator_baseline (catalog only) replays (measured s, a), as
  the report does, and (true s, a), which leaves out the perception part of the gap: agreement
  of its grasped with the recorded outcome; its s' against the recorded measured s' (from the
  measured s) and against the true s' (from the true s), on trials both call grasped;
- noise ceiling (the anchor): the world itself, another draw of the trial's hidden parameters
  (trial seed + DRAW_OFFSET) with the campaign's recorded gap, replays (true s, a): how well
  anything that knows the world's distribution can predict one trial. The replay puts the cube
  in the hand at s instead of carrying it there, so this ceiling also holds what the replay
  procedure itself misses; a second world draw (trial seed + 2 DRAW_OFFSET) replayed the same
  way gives the replay-against-replay ceiling, which holds only the world's own spread, and the
  baseline's (true s) agreement with the first draw is the physical gap alone.

With --scales the sensitivity: the baseline's agreement as a function of a scale k on the
declared gap, (a) with its perception errors scaled (input s_true + k (s - s_true), against the
recorded outcomes), (b) against replays of (true s, a) in gap worlds whose physical gap
(platform offset, centre of mass, pad torsion) is scaled by k.

  .venv/bin/python bench/reality_gap.py bags/gap_on_40 [--scales 0,0.5,1,2]
  .venv/bin/python bench/reality_gap.py bags/gap_on_40 --quick       # 5 trials, about a minute

On a large campaign, `--subset N` replays only the first N usable in-hand trials of its sealed
test set by trial seed (`--test-fraction`, the runner's sealed_test_fraction; a fixed subset,
whatever else is recorded). `--model` adds the data-driven model to the sensitivity (a): the
cell's classifier, chosen and fitted as `regrasp_report` does on the campaign's sealed training
trials, predicts the same trials from s_true + k (s - s_true); `--no-replays` computes that
and the perception figures only, without the simulations:

  .venv/bin/python bench/reality_gap.py bags/evidence_3304 --subset 80 --scales 0,0.5,1,2
  .venv/bin/python bench/reality_gap.py bags/evidence_3304 --subset 80 --scales 0,0.5,1,2 \
      --model --no-replays

`--check-rate N` instead describes the declared calibration acceptance check
(config/reality_gap.yaml, `acceptance`) on the default scene's cameras, no campaign needed: the
share of N proposals of the declared camera errors it accepts, and for the gap seeds named by
`--check-seeds` the first draw's disagreement and the accepted draw:

  .venv/bin/python bench/reality_gap.py --check-rate 2000000 --check-seeds 0,1000

Ends with one JSON line per figure: {"figure","ours","anchor","unit","ratio"}; ratio = ours /
anchor (agreement: < 1 means the baseline predicts worse than the noise ceiling; errors: > 1
means the baseline is that many times farther off than the ceiling or the paper's figure).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from regrasp_cell.bagio import read_campaign
from regrasp_cell.perception.state import fold_theta
from regrasp_cell.regrasp.dataset import IN_HAND, TRIALS_TOPIC
from regrasp_cell.regrasp.models import RegraspModels
from regrasp_cell.regrasp.records import USABLE_OUTCOMES
from regrasp_cell.regrasp.sealed import is_test
from regrasp_cell.regrasp.simulator_baseline import SimulatorBaseline
from regrasp_cell.sim.cell import SimCell, build_cell
from regrasp_cell.sim.reality_gap import (
    CameraError,
    CheckResult,
    RealityGap,
    reality_gap_from_dict,
)
from regrasp_cell.sim.scene import SceneConfig

DRAW_OFFSET = 1_000_003
"""The noise ceiling's world draw for trial seed t is t + DRAW_OFFSET (another trial's world)."""
PAPER_PERCEPTION_MM = 5.0
"""Paper 000, IV: "In practice, we were able to achieve accuracies on the order of 5mm"."""
QUICK_TRIALS = 5


@dataclasses.dataclass
class Trial:
    """One recorded in-hand trial: seed, measured and true s, a, grasped, s' (NaN: none)."""

    seed: int
    s: np.ndarray
    s_true: np.ndarray
    a: np.ndarray
    grasped: bool
    s_next: np.ndarray
    s_next_true: np.ndarray
    gap: dict | None


def trial_records(folders: list[str]) -> list[Any]:
    """Every recorded trial message of the campaigns (both conditions, failed ones included),
    read once for the usable trials and the outcome counts."""
    return [m.msg for folder in folders
            for t in read_campaign(folder, topics=[TRIALS_TOPIC]).trials
            for m in t.messages.get(TRIALS_TOPIC, [])]


def usable_trials(records: list[Any]) -> list[Trial]:
    """The usable in-hand trials with finite measured and true s."""
    out = []
    for r in records:
        s, s_true = np.asarray(r.s, float), np.asarray(r.s_true, float)
        if (int(r.condition) != IN_HAND or str(r.outcome) not in USABLE_OUTCOMES
                or not (np.all(np.isfinite(s)) and np.all(np.isfinite(s_true)))):
            continue
        hidden = json.loads(r.hidden_params_json or "{}")
        nan = np.full(3, np.nan)
        out.append(Trial(
            seed=int(r.seed), s=s, s_true=s_true, a=np.asarray(r.a, float),
            grasped=bool(r.grasped),
            s_next=np.asarray(r.s_next, float) if r.s_next_valid else nan,
            s_next_true=np.asarray(r.s_next_true, float) if r.s_next_true_valid else nan,
            gap=hidden.get("reality_gap")))
    return out


def check_rate(n: int, seeds: list[int]) -> int:
    """The declared acceptance check on the default scene's cameras: its acceptance share over
    ``n`` proposals of the declared camera errors, and the named gap seeds' draws."""
    from regrasp_cell.sim.reality_gap import load_reality_gap

    config_dir = Path(__file__).resolve().parents[1] / "config"
    declared = load_reality_gap("reality_gap.yaml", [config_dir])
    if declared is None or declared.acceptance is None:
        raise SystemExit("config/reality_gap.yaml declares no acceptance check")
    check, c = declared.acceptance, declared.calibration
    cameras = SceneConfig().cameras
    names = [cam.name for cam in cameras]
    poses = {cam.name: cam.T_world_camera() for cam in cameras}
    t0 = time.perf_counter()
    print(f"load average {os.getloadavg()[0]:.1f}; {time.strftime('%Y-%m-%d %H:%M')}; bound "
          f"{1e3 * check.max_disagreement_m:.1f} mm at {len(check.check_points_m)} points")
    rng = np.random.default_rng([20261222, 0x6A9])
    calibrated = np.array([poses[name] for name in names])
    accepted, spreads, offs = 0, [], []
    for start in range(0, n, 100_000):
        m = min(100_000, n - start)
        t = rng.normal(0.0, c.camera_translation_sigma_m, (m, len(names), 3))
        r = rng.normal(0.0, np.radians(c.camera_rotation_sigma_deg), (m, len(names), 3))
        b = rng.normal(0.0, declared.depth.bias_sigma_m, (m, len(names)))
        spread, off = check.disagreements(check.placements(t, r, b, calibrated))
        ok = spread <= check.max_disagreement_m
        accepted += int(ok.sum())
        spreads.append(spread[:1000])
        offs.append(off[ok])
    spread, off = np.concatenate(spreads), np.concatenate(offs)
    print(f"{accepted} of {n} proposals accepted ({accepted / n:.2e}); disagreement of a "
          f"proposal median {1e3 * np.median(spread):.1f} mm, p5 "
          f"{1e3 * np.percentile(spread, 5):.1f} mm; accepted proposals' largest distance from "
          "the truth median "
          f"{1e3 * np.median(off) if len(off) else float('nan'):.1f} mm")
    raw = dataclasses.replace(declared, acceptance=None)
    for seed in seeds:
        first = check.judge(raw.draw(seed, names).cameras, poses)
        gap = declared.draw(seed, names, poses)
        print(f"gap seed {seed}: first draw disagrees by {1e3 * first.disagreement_m:.2f} mm "
              f"({'accepted' if first.accepted else 'rejected'}); accepted draw after "
              f"{gap.check.rejected_draws} rejected: {1e3 * gap.check.disagreement_m:.2f} mm, "
              f"{1e3 * gap.check.max_error_m:.2f} mm from the truth")
        for name, e in gap.cameras.items():
            print(f"  {name}: {1e3 * np.linalg.norm(e.translation_m):.2f} mm, "
                  f"{np.degrees(np.linalg.norm(e.rotvec_rad)):.3f} deg, depth offset "
                  f"{1e3 * e.depth_bias_m:+.2f} mm")
    print(f"wall {time.perf_counter() - t0:.0f} s")
    print(json.dumps({"figure": "calibration_check_acceptance_share", "ours": accepted / n,
                      "anchor": None, "unit": "fraction", "ratio": None}))
    return 0


def saved_curve(path: Path) -> list[tuple[float, float]]:
    """The baseline's sensitivity (a) from a saved output of this bench (its figure lines)."""
    prefix, suffix = "sensitivity_perception_x", "_agreement_vs_noise_ceiling"
    curve = []
    for line in path.read_text().splitlines():
        if line.startswith("{"):
            row = json.loads(line)
            name = row.get("figure", "")
            if name.startswith(prefix) and name.endswith(suffix):
                curve.append((float(name[len(prefix):-len(suffix)]), float(row["ours"])))
    if not curve:
        raise SystemExit(f"--baseline-curve: no sensitivity figures in {path}")
    return sorted(curve)


def draw_curves(curves: dict[str, list[tuple[float, float]]], majority: float, path: Path,
                what: str) -> None:
    """Agreement with the recorded outcomes against the scale k on the perception errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for label, curve in curves.items():
        k, agree = zip(*sorted(curve), strict=True)
        ax.plot(k, agree, marker="o", label=label)
    ax.axhline(majority, color="grey", linestyle=":", label="majority class")
    ax.set_xlabel("scale k on the perception errors: input s_true + k (s - s_true)")
    ax.set_ylabel("agreement with the recorded outcome")
    ax.set_title(f"Sensitivity to the perception gap ({what})", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"wrote {path}")


def scaled_state(s: np.ndarray, s_true: np.ndarray, k: float) -> np.ndarray:
    """s_true + k (s - s_true), with the theta error taken modulo the cube's quarter turn (a
    measured theta of pi/4 - e and a true one of -pi/4 + e are 2 e apart, not pi/2) and the
    result folded into [-pi/4, pi/4) as measured states are."""
    error = np.array(s, dtype=float) - s_true
    error[:, 2] = fold_theta(error[:, 2])
    out = s_true + k * error
    out[:, 2] = fold_theta(out[:, 2])
    return out


def sealed_subset(trials: list[Trial], n: int, test_fraction: float) -> list[Trial]:
    """The first ``n`` trials of the sealed test set (regrasp.sealed) by trial seed."""
    test = [t for t in trials if is_test(t.seed, test_fraction)]
    return sorted(test, key=lambda t: t.seed)[:n]


def model_sensitivity(folders: list[str], trials: list[Trial], scales: list[float]) -> (
        list[tuple[float, float]]):
    """The data-driven classifier's agreement with the recorded outcomes of ``trials`` from
    inputs s_true + k (s - s_true), for each scale k: the classifier regrasp_report reports
    (variant chosen by cross-validation and fitted on the sealed training trials of
    ``folders``; config/regrasp_validation.yaml), thresholded at 0.5."""
    from regrasp_cell.regrasp.dataset import read_campaigns
    from regrasp_cell.regrasp.report_cli import load_config
    from regrasp_cell.regrasp.sealed import sealed_split
    from regrasp_cell.regrasp.validation import chosen_config

    data, _ = read_campaigns(folders)
    config = load_config(None)
    sealed = sealed_split(data, config.test_fraction)
    train, test = sealed.train, sealed.test
    test_seeds = {int(v) for v in data.seed[test]}
    if any(t.seed not in test_seeds for t in trials):
        raise SystemExit("--model: a replayed trial is not in the report's sealed test set")
    trained = data.subset(train)
    config, _ = chosen_config(trained, config)
    models = RegraspModels(**config.model_options()).fit(trained, require_classifier=False)
    s = np.array([t.s for t in trials])
    s_true = np.array([t.s_true for t in trials])
    a = np.array([t.a for t in trials])
    recorded = np.array([t.grasped for t in trials])
    out = []
    for k in scales:
        p = models.p_grasped(IN_HAND, scaled_state(s, s_true, k), a)
        out.append((k, float(np.mean((p >= 0.5) == recorded))))
    return out


def outcome_counts(records: list[Any]) -> dict[str, int]:
    """Every recorded trial's outcome (both conditions, failed ones included), counted."""
    counts: dict[str, int] = {}
    for r in records:
        key = f"{'in_hand' if int(r.condition) == IN_HAND else 'platform'}/{r.outcome}"
        counts[key] = counts.get(key, 0) + 1
    return dict(sorted(counts.items()))


def failed_fraction(counts: dict[str, int]) -> float:
    """The fraction of trials that measured nothing (outcome outside USABLE_OUTCOMES)."""
    total = sum(counts.values())
    failed = sum(v for k, v in counts.items() if k.split("/", 1)[1] not in USABLE_OUTCOMES)
    return failed / total if total else float("nan")


def recorded_gap(record: dict | None, scale: float = 1.0) -> RealityGap | None:
    """The campaign's gap as its bags recorded it, its errors scaled by ``scale``."""
    if record is None:
        return None
    config = dataclasses.replace(reality_gap_from_dict(record["config"]), scale=1.0)
    cameras = {n: CameraError(tuple(scale * v for v in e["translation_m"]),
                              tuple(scale * v for v in e["rotvec_rad"]),
                              scale * e["depth_bias_m"])
               for n, e in record["cameras"].items()}
    # the acceptance check's verdict holds for the recorded errors only (and is absent in bags
    # from before the check was declared)
    check = record.get("calibration_check") if scale == 1.0 else None
    return RealityGap(config=dataclasses.replace(config, scale=scale), seed=int(record["seed"]),
                      platform_offset=tuple(scale * v for v in record["platform_offset_m_rad"]),
                      cameras=cameras, check=None if check is None else CheckResult(**check))


class WorldReplay(SimulatorBaseline):
    """The same replay in the simulated world itself: randomized hidden parameters (one draw
    per call of `draw`) and the campaign's reality gap; the cell still believes the scene
    config's calibration. For the noise ceiling only: it knows the world's distribution."""

    def __init__(self, gap: RealityGap | None) -> None:
        self.gap = gap
        super().__init__()

    def _build_cell(self) -> SimCell:
        return build_cell(SceneConfig(cameras=()), seed=0, reality_gap=self.gap)

    def draw(self, seed: int) -> None:
        self.cell.rerandomize(seed)


def xy_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    both = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    return np.linalg.norm(a[both, :2] - b[both, :2], axis=1)


def replay_all(replay, states: np.ndarray, trials: list[Trial],
               world: WorldReplay | None = None,
               extra_offset: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Replay every trial's (state, a); in ``world``, each in a draw of its own (the trial's
    seed + DRAW_OFFSET + ``extra_offset``)."""
    grasped, s_next = np.zeros(len(trials), bool), np.full((len(trials), 3), np.nan)
    for k, (s, t) in enumerate(zip(states, trials, strict=True)):
        if world is not None:
            world.draw(t.seed + DRAW_OFFSET + extra_offset)
        grasped[k], s_next[k] = replay(s, t.a)
    return grasped, s_next


def stats(errors: np.ndarray) -> tuple[float, float]:
    if len(errors) == 0:
        return float("nan"), float("nan")
    return float(np.median(errors)), float(np.percentile(errors, 95))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("campaigns", nargs="*", help="campaign folders (bags/<campaign>)")
    parser.add_argument("--check-rate", type=int, default=0, metavar="N",
                        help="only describe the declared calibration check on N proposals")
    parser.add_argument("--check-seeds", default="0,1000",
                        help="with --check-rate: gap seeds whose draws to show")
    parser.add_argument("--quick", action="store_true", help=f"first {QUICK_TRIALS} trials")
    parser.add_argument("--scales", default="", help="sensitivity: comma-separated gap scales")
    parser.add_argument("--subset", type=int, default=0, metavar="N",
                        help="only the first N usable in-hand trials of the sealed test set by "
                             "trial seed (0: every usable in-hand trial)")
    parser.add_argument("--test-fraction", type=float, default=0.3,
                        help="the campaign's sealed_test_fraction (config/regrasp.yaml), for "
                             "--subset")
    parser.add_argument("--model", action="store_true",
                        help="sensitivity (a) of the data-driven model too, fitted as "
                             "regrasp_report fits it on the sealed training trials")
    parser.add_argument("--no-replays", action="store_true",
                        help="no simulation: perception figures and --model only")
    parser.add_argument("--png", type=Path, default=None,
                        help="draw the sensitivity (a) curves of this run to this PNG file")
    parser.add_argument("--baseline-curve", type=Path, default=None, metavar="OUTPUT",
                        help="with --png: also draw the baseline's curve (a) from a saved output "
                             "of this bench on the same trials (its sensitivity figure lines)")
    parser.add_argument("--gap-off", nargs="*", default=[],
                        help="campaign folders of the same cell without the gap: their share of "
                             "failed trials (queue picks, perception, motion) is the anchor of "
                             "the gap world's")
    args = parser.parse_args(argv)
    if args.check_rate:
        return check_rate(args.check_rate, [int(v) for v in args.check_seeds.split(",") if v])
    if not args.campaigns:
        parser.error("campaign folders are needed (or --check-rate)")
    t0 = time.perf_counter()
    records = trial_records(args.campaigns)
    trials = usable_trials(records)
    distinct = {json.dumps(t.gap, sort_keys=True) for t in trials}
    print(f"{len(distinct)} distinct reality_gap record(s) among the {len(trials)} usable in-hand "
          "trials read" + (": the trials do not share one gap" if len(distinct) > 1 else ""))
    if args.subset:
        trials = sealed_subset(trials, args.subset, args.test_fraction)
    if args.quick:
        trials = trials[:QUICK_TRIALS]
    if not trials:
        raise SystemExit(f"no usable in-hand trials in {args.campaigns}")
    n = len(trials)
    s = np.array([t.s for t in trials])
    s_true = np.array([t.s_true for t in trials])
    recorded = np.array([t.grasped for t in trials])
    s_next = np.array([t.s_next for t in trials])
    s_next_true = np.array([t.s_next_true for t in trials])
    gap_record = trials[0].gap
    print(f"{n} in-hand trials of {args.campaigns}; reality gap "
          f"{'recorded, seed ' + str(gap_record['seed']) if gap_record else 'none'}; "
          f"load average {os.getloadavg()[0]:.1f}; {time.strftime('%Y-%m-%d %H:%M')}")

    if gap_record:
        dx, dy, dz, dyaw = gap_record["platform_offset_m_rad"]
        print(f"drawn platform error: {1e3 * dx:+.2f} {1e3 * dy:+.2f} {1e3 * dz:+.2f} mm, "
              f"yaw {np.degrees(dyaw):+.3f} deg")
        for name, e in gap_record["cameras"].items():
            print(f"drawn {name} error: {1e3 * np.linalg.norm(e['translation_m']):.2f} mm, "
                  f"{np.degrees(np.linalg.norm(e['rotvec_rad'])):.3f} deg, depth offset "
                  f"{1e3 * e['depth_bias_m']:+.2f} mm")
        check = gap_record.get("calibration_check")
        if check:
            print(f"calibration check: accepted after {check['rejected_draws']} rejected draws; "
                  f"views disagree by {1e3 * check['disagreement_m']:.2f} mm at most, "
                  f"{1e3 * check['max_error_m']:.2f} mm from the check points' truth")
    counts = outcome_counts(records)
    print(f"outcomes: {counts}; failed fraction {failed_fraction(counts):.3f}")
    counts_off = outcome_counts(trial_records(args.gap_off)) if args.gap_off else {}
    if counts_off:
        print(f"outcomes without the gap ({args.gap_off}): {counts_off}; failed fraction "
              f"{failed_fraction(counts_off):.3f}")

    perception_s = xy_error(s, s_true)
    perception_s_next = xy_error(s_next, s_next_true)
    theta_err = np.degrees(np.abs(s[:, 2] - s_true[:, 2]))

    scales = [float(text) for text in filter(None, args.scales.split(","))]
    majority = max(recorded.mean(), 1 - recorded.mean())
    print(f"recorded grasped {recorded.mean():.3f} (majority class {majority:.3f})")
    print(f"perception s error (x, y) mm: median {stats(perception_s)[0]:.2f}, p95 "
          f"{stats(perception_s)[1]:.2f} (n {len(perception_s)}); theta deg median "
          f"{np.median(theta_err):.2f}; s' error median {stats(perception_s_next)[0]:.2f}, p95 "
          f"{stats(perception_s_next)[1]:.2f} (n {len(perception_s_next)})")
    model_curve = model_sensitivity(args.campaigns, trials, scales) if args.model else []
    for k, agree in model_curve:
        print(f"scale {k:g}: data-driven model agreement with perception errors x{k:g} "
              f"{agree:.3f}")
    replayed = None if args.no_replays else replays(trials, gap_record, scales)
    if args.png:
        curves = {}
        if model_curve:
            curves["data-driven (cell's classifier)"] = model_curve
        if replayed is not None:
            curves["catalog simulator baseline"] = [(k, a) for k, a, _ in replayed[1]]
        if args.baseline_curve:
            curves["catalog simulator baseline"] = saved_curve(args.baseline_curve)
        draw_curves(curves, majority, args.png,
                    f"{n} {'sealed-test ' if args.subset else ''}in-hand trials")
    print(f"wall {time.perf_counter() - t0:.0f} s")

    def figure(name: str, ours: float, anchor: float, unit: str) -> None:
        print(json.dumps({"figure": name, "ours": round(float(ours), 4),
                          "anchor": round(float(anchor), 4), "unit": unit,
                          "ratio": round(float(ours) / float(anchor), 4) if anchor else None}))

    if counts_off:
        figure("failed_trial_fraction_vs_gap_off", failed_fraction(counts),
               failed_fraction(counts_off), "fraction")
    figure("perception_s_error_median_vs_paper", stats(perception_s)[0], PAPER_PERCEPTION_MM,
           "mm")
    figure("perception_s_error_p95_vs_paper", stats(perception_s)[1], PAPER_PERCEPTION_MM, "mm")
    for k, agree in model_curve:
        figure(f"sensitivity_model_perception_x{k:g}_agreement_vs_majority_class", agree,
               majority, "fraction")
    if replayed is None:
        return 0
    rows, sensitivity = replayed
    ceiling_agree, (ceiling_med, ceiling_p95) = rows[
        "world, another draw (true s) vs true s' [ceiling]"]
    meas_agree, (meas_med, meas_p95) = rows["baseline (measured s) vs measured s'"]
    true_agree, (true_med, true_p95) = rows["baseline (true s) vs true s'"]
    phys_agree, (phys_med, phys_p95) = rows["baseline (true s) vs world replay"]
    rep_agree, (rep_med, rep_p95) = rows[
        "world replay vs world replay, another draw [replay ceiling]"]
    figure("baseline_outcome_agreement_vs_noise_ceiling", meas_agree, ceiling_agree, "fraction")
    figure("baseline_true_s_outcome_agreement_vs_noise_ceiling", true_agree, ceiling_agree,
           "fraction")
    figure("baseline_s_next_error_median_vs_noise_ceiling", meas_med, ceiling_med, "mm")
    figure("baseline_s_next_error_p95_vs_noise_ceiling", meas_p95, ceiling_p95, "mm")
    figure("baseline_true_s_s_next_error_median_vs_noise_ceiling", true_med, ceiling_med, "mm")
    figure("baseline_true_s_s_next_error_p95_vs_noise_ceiling", true_p95, ceiling_p95, "mm")
    figure("baseline_vs_world_replay_agreement_vs_replay_ceiling", phys_agree, rep_agree,
           "fraction")
    figure("baseline_vs_world_replay_s_next_error_median_vs_replay_ceiling", phys_med, rep_med,
           "mm")
    figure("baseline_vs_world_replay_s_next_error_p95_vs_replay_ceiling", phys_p95, rep_p95,
           "mm")
    for k, agree_perception, agree_world in sensitivity:
        figure(f"sensitivity_perception_x{k:g}_agreement_vs_noise_ceiling", agree_perception,
               ceiling_agree, "fraction")
        figure(f"sensitivity_physical_x{k:g}_agreement_vs_replay_ceiling", agree_world,
               rep_agree, "fraction")
    return 0


def replays(trials: list[Trial], gap_record: dict | None, scales: list[float]) -> tuple[
        dict[str, tuple[float, tuple[float, float]]], list[tuple[float, float, float]]]:
    """The simulations: baseline and world replays of every trial's (s, a), printed, and the
    sensitivity to the scales (see the module docstring)."""
    s = np.array([t.s for t in trials])
    s_true = np.array([t.s_true for t in trials])
    recorded = np.array([t.grasped for t in trials])
    s_next = np.array([t.s_next for t in trials])
    s_next_true = np.array([t.s_next_true for t in trials])
    baseline = SimulatorBaseline()
    b_meas, b_meas_next = replay_all(baseline.replay, s, trials)
    b_true, b_true_next = replay_all(baseline.replay, s_true, trials)
    world = WorldReplay(recorded_gap(gap_record))
    w_true, w_true_next = replay_all(world.replay, s_true, trials, world)
    w_other, w_other_next = replay_all(world.replay, s_true, trials, world, DRAW_OFFSET)
    world.close()

    rows = {
        "baseline (measured s) vs measured s'": (np.mean(b_meas == recorded),
                                                 stats(xy_error(b_meas_next, s_next))),
        "baseline (true s) vs true s'": (np.mean(b_true == recorded),
                                         stats(xy_error(b_true_next, s_next_true))),
        "world, another draw (true s) vs true s' [ceiling]": (
            np.mean(w_true == recorded), stats(xy_error(w_true_next, s_next_true))),
        "baseline (true s) vs world replay": (
            np.mean(b_true == w_true), stats(xy_error(b_true_next, w_true_next))),
        "world replay vs world replay, another draw [replay ceiling]": (
            np.mean(w_other == w_true), stats(xy_error(w_other_next, w_true_next))),
    }
    for name, (agree, (med, p95)) in rows.items():
        print(f"{name}: outcome agreement {agree:.3f}, s' error median {med:.2f} mm, "
              f"p95 {p95:.2f} mm")

    sensitivity = []
    for k in scales:
        g_k, _ = replay_all(baseline.replay, scaled_state(s, s_true, k), trials)
        scaled = WorldReplay(recorded_gap(gap_record, k))
        w_k, _ = replay_all(scaled.replay, s_true, trials, scaled)
        scaled.close()
        sensitivity.append((k, float(np.mean(g_k == recorded)), float(np.mean(b_true == w_k))))
        print(f"scale {k:g}: baseline agreement with perception errors x{k:g} "
              f"{sensitivity[-1][1]:.3f}; baseline (true s) against the world with its physical "
              f"gap x{k:g} {sensitivity[-1][2]:.3f}")
    baseline.close()
    return rows, sensitivity


if __name__ == "__main__":
    raise SystemExit(main())

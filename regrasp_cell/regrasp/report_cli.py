"""`regrasp_report`: paper 000's validation (Tables I-II, Figs. 5-9) of recorded campaigns.

    regrasp_report CAMPAIGN [CAMPAIGN ...] [--bag-root bags] [--out DIR] [--config FILE]
                   [--simulator] [--save-model DIR] [--ray-address ADDRESS|local]

Reads the campaigns' RegraspTrial records (corrupt bags are reported and skipped) and their
sealed split (regrasp.sealed: the test fraction each trial's start event recorded; the config's
test_fraction for campaigns recorded before it), chooses each condition's classifier variant by
cross-validation on the training trials, fits the data-driven models on them, and only then
compares them with the majority class, the geometric baseline (and, with --simulator, the
simulator baseline) on the sealed test trials. Every printed line says its split: [train-CV]
or [sealed test]. Writes report.md, summary.json and the figures to DIR (default
<bag-root>/<first campaign>/report/). With --save-model, models fitted on all the trials (with
the variants chosen on the training trials) are saved for regrasp_model_server.
With --ray-address the fits' cross-validation sums run as Ray tasks (regrasp.rowblocks): on the
cluster at ADDRESS (as the sharded campaigns' --ray-address), or on a Ray started for the report
with `local`; the answers are those of the in-process fit.

A model whose condition has too few trials for it (regrasp.sufficiency: e.g. one platform
failure among the training trials) is not fitted: the report says so with the counts and
the minimum, and everything else (the other models, the baselines, the saved bundle) is still
produced. The model is not saved only when neither classifier can be fitted (exit status 1,
after the report).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

import yaml

from regrasp_cell.bagio import campaign_folder
from regrasp_cell.bagio.errors import BagReadError
from regrasp_cell.regrasp.dataset import IN_HAND, read_campaigns
from regrasp_cell.regrasp.errors import FitError
from regrasp_cell.regrasp.models import RegraspModels
from regrasp_cell.regrasp.report import write_report
from regrasp_cell.regrasp.rowblocks import IN_PROCESS, Executor, check_ray_address, fit_on
from regrasp_cell.regrasp.sealed import SEALED_TEST, TRAIN_CV
from regrasp_cell.regrasp.validation import ValidationConfig, validate

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "config" / "regrasp_validation.yaml"


def load_config(path: Path | None) -> ValidationConfig:
    path = path or DEFAULT_CONFIG
    if not path.exists():
        return ValidationConfig()
    values = (yaml.safe_load(path.read_text()) or {}).get("validation", {})
    return ValidationConfig(**values)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="regrasp_report", description=__doc__.splitlines()[0])
    parser.add_argument("campaigns", nargs="+", help="campaign folder names under the bag root")
    parser.add_argument("--bag-root", type=Path, default=Path("bags"))
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--config", type=Path, default=None, help="validation YAML file")
    parser.add_argument(
        "--simulator", action="store_true", help="also replay the test trials in the nominal sim"
    )
    parser.add_argument(
        "--save-model", type=Path, default=None, help="save models fitted on all trials here"
    )
    parser.add_argument(
        "--ray-address", default=IN_PROCESS, metavar="ADDRESS|local",
        help="run the fits' CV sums as Ray tasks: a cluster's address (HOST:PORT, "
        "ray://HOST:PORT, auto) or local (a Ray started here); default: in this process",
    )
    args = parser.parse_args(argv)
    try:
        folders = [campaign_folder(args.bag_root, c) for c in args.campaigns]
        names = [folder.name for folder in folders]
        config = load_config(args.config)
        check_ray_address(args.ray_address, "--ray-address")
    except (ValueError, TypeError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    with contextlib.ExitStack() as stack:
        try:
            executor = stack.enter_context(fit_on(args.ray_address, field_name="--ray-address"))
        except ValueError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        return _report(args, folders, names, config, executor)


def _report(args: argparse.Namespace, folders: list[Path], names: list[str],
            config: ValidationConfig, executor: Executor) -> int:
    """Read, validate, write the report and (with --save-model) save the models; the fits'
    sums run on executor (fit_on)."""
    try:
        data, skipped = read_campaigns(folders)
    except BagReadError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    for note in skipped:
        print(f"skipped: {note}", file=sys.stderr)
    simulator = None
    if args.simulator:
        from regrasp_cell.regrasp.simulator_baseline import SimulatorBaseline

        simulator = SimulatorBaseline().predict
    try:
        result = validate(data, config, simulator)
    except (FitError, ValueError) as error:
        print(f"error: cannot validate {', '.join(names)}: {error}", file=sys.stderr)
        return 1
    out = args.out or folders[0] / "report"
    report = write_report(
        result.conditions, out, density=result.density,
        title=f"Regrasp validation: {', '.join(names)}", not_fitted=result.not_fitted,
        split=result.split.to_dict() if result.split else None, choices=result.choices,
    )
    summary = json.loads((out / "summary.json").read_text())
    hand = data.subset(data.condition_rows(IN_HAND))
    split = summary["split"]
    print(f"trials: {len(data)} ({len(hand)} in hand, {len(data) - len(hand)} on the platform); "
          f"trained on {result.n_train}, tested on {result.n_test} (sealed: {split['hash']} of "
          f"the seed below test_fraction {split['test_fraction']:g}, {split['source']})")
    for condition, choice in summary["choices"].items():
        scores = ", ".join(f"{v} {loss:.3f}" for v, loss in choice.get("cv_log_loss", {}).items())
        print(f"[{TRAIN_CV}] choice {condition:9s}: "
              f"{choice['variant']} {choice.get('configured', '')}".rstrip()
              + (f" (CV log-loss: {scores})" if scores else f" ({choice.get('reason', '')})"))
    for condition, row in summary["table_i_accuracy"].items():
        cells = ", ".join(f"{m} {100 * v:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"
                          for m, v in row.items()
                          for lo, hi in [summary["table_i_interval"][condition][m]])
        print(f"[{SEALED_TEST}] Table I  {condition:9s}: {cells}")
    for condition, row in summary["table_ii_mean_pose_error_mm"].items():
        cells = ", ".join(f"{m} {v:.1f} mm" for m, v in row.items())
        print(f"[{SEALED_TEST}] Table II {condition:9s}: {cells}")
    for condition, evidence in summary["evidence"].items():
        if evidence:
            cells = ", ".join(f"vs {m} {100 * d['difference']:+.1f} % "
                              f"[{100 * d['low']:+.1f}, {100 * d['high']:+.1f}]"
                              for m, d in evidence["accuracy_difference"].items())
            t = evidence["calibration_test"]
            print(f"[{SEALED_TEST}] Evidence {condition:9s}: data-driven {cells}; "
                  f"ECE {t['ece']:.3f} "
                  f"(calibration p = {t['p_value']:.2f})")
    for condition, notes in result.not_fitted.items():
        for note in notes:
            print(f"Not fitted {condition:9s}: {note['reason']}")
    print(f"report: {report} (summary.json and the figures beside it)")
    print(f"fits ran {executor.record.describe()}")
    if args.save_model is None:
        print("next: add --save-model bags/models/regrasp to save models for "
              "regrasp_model_server")
        return 0
    try:
        models = RegraspModels(**(result.config or config).model_options()).fit(data)
    except FitError as error:
        print(f"error: model not saved: {error}", file=sys.stderr)
        return 1
    models.save(args.save_model)
    print(f"model (all {len(data)} trials): {args.save_model}; fits ran "
          f"{executor.record.describe()}")
    for reason in models.not_fitted.values():
        print(f"  {reason}")
    print(NEXT.format(model=args.save_model, condition=0 if models.in_hand else 1))
    return 0


NEXT = """next: serve it:  .venv/bin/regrasp_model_server --ros-args -p model_path:={model}
      query it:  ros2 service call /regrasp_model_server/predict \\
                   regrasp_cell_interfaces/srv/PredictRegrasp \\
                   "{{condition: {condition}, states: [0.0, 0.0, 0.0], actions: [20.0, 25.0, 0.8]}}"
      (README.md "Running nodes", docs/nodes.md regrasp_model_server)"""


if __name__ == "__main__":
    sys.exit(main())

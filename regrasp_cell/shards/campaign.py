"""`cell CELL --shards N`: one campaign as N cell processes under Ray.

Ray places the shards (one CPU each, so `--shards auto` is the cluster's CPU count), restarts a
shard whose worker or node died, and carries the finished bags of shards on other machines to
the head (`intake`); this module only plans the shards, starts them, shows one progress bar
and says how the campaign ended. The command runs on the machine whose filesystem holds the
bag root: a local Ray it starts itself, or `--ray-address` / $RAY_ADDRESS for a cluster.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from regrasp_cell.bagio.boundary import campaign_folder
from regrasp_cell.bagio.campaign import SHARDS_FILE, campaign_index
from regrasp_cell.ros.cell import CellSpec, check_parameters, node_parameters
from regrasp_cell.ros.params import config_type_of
from regrasp_cell.ros.registry import node_class
from regrasp_cell.shards.intake import ShardReport, ShardState, TrialIntake
from regrasp_cell.shards.plan import ShardPlan, settle_plan
from regrasp_cell.shards.shard import ShardJob, run_shard

AUTO = "auto"
MIN_SHARDED = 2  # what `--shards auto` is checked as before the cluster's size is known
PROGRESS_PERIOD_S = 0.5
RECORDER_EXECUTABLE = "bag_recorder"
WATCHED_OUTCOMES = ("lost", "fault")
"""Outcomes the progress bar counts beside the trials (cubes lost, faults of the cells)."""
LOCAL_RAY_SYSTEM_CONFIG = {"worker_niceness": 0}
"""Ray starts its workers at niceness 15 by default (to keep its own daemons responsive); a
shard's cell is the campaign's work and gets the user's priority, as a plain cell does (under
load a niced shard ran at half the speed of a plain cell). A cluster started by hand sets it
with RAY_worker_niceness=0 (docs/scaling.md)."""


def start_ray(address: str | None) -> None:
    """Join the Ray cluster at address, or start a local Ray with LOCAL_RAY_SYSTEM_CONFIG when
    it is None or "local" (the sharded campaigns' and the fits' one start-up)."""
    import ray

    # a copy: ray.init adds this session's spilling settings to the dict it is given, and a
    # second local Ray of the process (the model server's next fit) must not inherit them
    local = ({} if address not in (None, "local")
             else {"_system_config": dict(LOCAL_RAY_SYSTEM_CONFIG)})
    ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING, **local)


@contextlib.contextmanager
def ray_session(address: str | None) -> Iterator[None]:
    """start_ray(address) for the duration of a with block, then ray.shutdown()."""
    import ray

    start_ray(address)
    try:
        yield
    finally:
        ray.shutdown()


class _RayIntake:
    """A shard's view of the head's TrialIntake actor (blocking calls: a shard sends its bags
    one at a time, in order)."""

    def __init__(self, handle) -> None:
        self._handle = handle

    def indexed(self, shard: int) -> list[dict]:
        import ray

        return ray.get(self._handle.indexed.remote(shard))

    def put(self, shard: int, record: dict, files: dict[str, bytes]) -> bool:
        import ray

        return ray.get(self._handle.put.remote(shard, record, files))

    def started(self, shard: int, node_id: str) -> None:
        import ray

        ray.get(self._handle.started.remote(shard, node_id))

    def ended(self, shard: int, state: ShardState, detail: str = "") -> None:
        import ray

        ray.get(self._handle.ended.remote(shard, state, detail))


def _shard_task(job: ShardJob, intake_handle) -> tuple[int, ShardState, str]:
    """The Ray task of one shard: (shard, how it ended, the node it ran on)."""
    import ray

    node_id = ray.get_runtime_context().get_node_id()
    return job.shard, run_shard(job, _RayIntake(intake_handle), node_id), node_id


@dataclass
class ShardedCampaign:
    """A campaign of one cell file, planned as shards; `run()` runs it to its end."""

    spec: CellSpec
    sets: list[str]  # the user's --set items, as typed: each shard's cell checks them again
    shards: str  # a count, or "auto"
    ray_address: str | None
    shared_bag_root: bool
    runner: str
    recorder: str
    campaign: str
    seed: int
    planned: int | None  # trials of the campaign when the runner says (its `trials`)
    head_folder: Path

    @classmethod
    def prepare(cls, spec: CellSpec, sets: list[str], shards: str,
                ray_address: str | None, *, shared_bag_root: bool = False) -> ShardedCampaign:
        """Check what can be checked before Ray starts (every parameter, and the runner's
        config with its shard count); ValueError naming the problem."""
        overrides = check_parameters(spec, sets)
        if shards != AUTO and not (shards.isdigit() and int(shards) >= 1):
            raise ValueError(f"--shards wants a count >= 1 or auto, got {shards!r}")
        required = [n for n in spec.nodes if n.required]
        recorders = [n for n in spec.nodes if n.executable == RECORDER_EXECUTABLE]
        if len(required) != 1 or len(recorders) != 1:
            raise ValueError(f"cell {spec.cell} cannot run as shards: it needs one required "
                             "runner node and one bag_recorder")
        runner = required[0].name
        params = node_parameters(spec, runner, overrides)
        config_type = config_type_of(node_class(required[0].executable))
        if "shard" not in params or config_type is None:
            raise ValueError(f"cell {spec.cell}'s runner {runner} does not run on the campaign "
                             "engine: it cannot run as shards")
        fields = {f.name for f in dataclasses.fields(config_type)}
        config_type(**{**{k: v for k, v in params.items() if k in fields},
                       "shards": MIN_SHARDED if shards == AUTO else int(shards), "shard": 0})
        bag_root = Path(node_parameters(spec, recorders[0].name, overrides)["bag_root"])
        trials = params.get("trials")
        return cls(spec, sets, shards, ray_address, shared_bag_root, runner,
                   recorders[0].name, str(params["campaign"]), int(params["seed"]),
                   trials if isinstance(trials, int) and trials > 0 else None,
                   campaign_folder(bag_root.resolve(), str(params["campaign"])))

    def _shard_count(self, ray) -> int:
        if self.shards != AUTO:
            return int(self.shards)
        recorded = self.head_folder / SHARDS_FILE
        if recorded.exists():  # a resumed campaign keeps its shards
            return ShardPlan.from_json(recorded.read_text()).shard_count
        return max(1, int(ray.cluster_resources().get("CPU", 1)))

    def run(self) -> int:
        """0 when every shard ended its part, 1 when one ended the campaign incomplete,
        2 when it could not start."""
        import ray
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        start_ray(self.ray_address)
        try:
            count = self._shard_count(ray)
            try:
                plan = settle_plan(self.head_folder, ShardPlan.new(
                    self.spec.cell, self.campaign, self.seed, count))
            except ValueError as error:
                print(f"error: {error}", file=sys.stderr)
                return 2
            head = ray.get_runtime_context().get_node_id()
            intake = ray.remote(TrialIntake).options(
                num_cpus=0, scheduling_strategy=NodeAffinitySchedulingStrategy(head, soft=False)
            ).remote(str(self.head_folder), plan)
            jobs = [ShardJob(str(self.spec.path), tuple(self.sets), self.runner,
                             self.recorder, self.campaign, k, count, str(self.head_folder),
                             self.shared_bag_root, os.getcwd()) for k in range(count)]
            task = ray.remote(_shard_task).options(num_cpus=1, max_retries=jobs[0].max_cell_starts)
            pending = [task.remote(job, intake) for job in jobs]
            results = self._follow(ray, pending, intake, count)
            return self._summarize(results, ray.get(intake.reports.remote()))
        except KeyboardInterrupt:
            print(f"stopped: the campaign resumes with the same command ({self.head_folder})",
                  file=sys.stderr)
            return 130
        finally:
            ray.shutdown()

    def _follow(self, ray, pending: list, intake, count: int) -> list[tuple[int, ShardState, str]]:
        """Wait for the shards, drawing one progress bar for the campaign."""
        results: list[tuple[int, ShardState, str]] = []
        bar = tqdm(total=self.planned, desc=f"campaign {self.campaign} ({count} shards)",
                   unit="trial", file=sys.stderr, mininterval=PROGRESS_PERIOD_S)
        try:
            while pending:
                done, pending = ray.wait(pending, timeout=PROGRESS_PERIOD_S)
                results += ray.get(done)
                self._draw(bar, ray.get(intake.reports.remote()))
            self._draw(bar, ray.get(intake.reports.remote()))
        finally:
            bar.close()
        return results

    def _draw(self, bar: tqdm, reports: list[ShardReport]) -> None:
        """Redraw the bar when the trials or the shards' states changed (a log, not a
        terminal, then gets a line per change, not one per poll)."""
        index, _ = campaign_index(self.head_folder)
        outcomes = [record.outcome for _, record in index.values()]
        running = sum(r.state in (ShardState.RUNNING, ShardState.RESTARTING) for r in reports)
        restarts = sum(max(0, r.starts - 1) for r in reports)
        failed = sum(r.state is ShardState.FAILED for r in reports)
        watched = ", ".join(f"{name} {outcomes.count(name)}" for name in WATCHED_OUTCOMES)
        note = (f"{watched}; shards: {running} running, {restarts} restarts, "
                f"{failed} failed")
        if len(index) != bar.n or note != bar.postfix:
            bar.set_postfix_str(note, refresh=False)
            bar.update(len(index) - bar.n)

    def _summarize(self, results: list[tuple[int, ShardState, str]],
                   reports: list[ShardReport]) -> int:
        index, problems = campaign_index(self.head_folder)
        nodes = {node for _, _, node in results}
        print(f"campaign {self.campaign}: {len(index)} trials in {self.head_folder} from "
              f"{len(results)} shards on {len(nodes)} Ray node(s)", file=sys.stderr)
        for note in problems:
            print(f"warning: {note}", file=sys.stderr)
        failed = [r for r in reports if r.state is ShardState.FAILED]
        for report in failed:
            print(f"error: shard {report.shard} ended the campaign incomplete: "
                  f"{report.detail}", file=sys.stderr)
        return 1 if failed else 0

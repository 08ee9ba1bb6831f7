"""Soak of the regrasp cell: one campaign with faults drawn at high rates while the runner, the
perception and the simulator process group are each SIGKILLed several times, then every trial
checked against ground truth and the fault log.

The cell's groups (config/regrasp.cell.yaml: sim, pose_estimator, bag_recorder,
regrasp_runner) run as `cell --processes` runs them, one process each, but supervised by this
bench on a DDS domain leased for it (`regrasp_cell.ros.domains`), so that one group can die and
come back while the others run: a killed simulator or perception group is restarted
`--restart-delay-s` wall s later (long enough for the runner to see it gone), a runner that was
killed or ended its campaign with exit 1 (faults in a row) is started again with the same
command, which resumes the campaign. The kill moments are drawn from `--seed`: a trial count
after which each kill comes, and a wall delay within that trial. The bench listens to
/trial_events itself to time them.

Checks, once the campaign is complete (from its index and bags, `regrasp_cell.bagio`):
- `soak_trials`: trials indexed; `soak_trials_lost`: ids in 0..N-1 with no index line;
  `soak_trials_duplicated`: index lines beyond the first for an id (and ids outside 0..N-1).
- `soak_trials_mislabeled`: trials whose outcome the fit uses (`USABLE_OUTCOMES`) and which
  ground truth contradicts (s or s' more than `--tol-mm` / `--tol-rad` from s_true / s_next_true,
  s_true being the truth when s was used and s_next_true the truth at the capture of the look that
  measured s'; grasped or out of plane with no true cube within the runner's
  `max_in_hand_offset_mm` of the hand centre then; on_platform with no cube on the platform, or
  lost with one there, in the trial's last /sim/ground_truth) or whose bag holds an ignored
  gripper command that no recorded resend answered (`unanswered_ignores`: each ignore needs a
  COMMAND_RESENT event of the gripper driver after it, and a resend without effect needs the next
  attempt's; the fault log does not say which command was ignored, so an ignored open of open
  fingers, which the runner rightly does not resend, counts too). A nudge is a disturbance the
  label may contain (docs/nodes.md "Faults": the runner measures a cube kept from an earlier trial
  again before its use and ends the trial as a fault when it moved; one nudged while the hand
  works on it is what happened to the cube); it counts only through the truth checks. A dropped
  camera frame is judged by the truth check, a slow driver or a dropped clock tick changes
  timing only.
- `soak_kills_survived`: kills after which the campaign went on to record a trial.
- `soak_stall_reaction_s`: the longest wall time from a simulator kill to the runner's next
  TRIAL_ENDED with outcome "fault".
- `soak_perception_reaction_s`: the same for the perception kills whose next ended trial is a
  fault (the one in flight, or the next to ask); a kill that came and went while no trial
  asked the estimator ends no trial, and one whose next trial ended `timeout` is counted in
  the figure's `timeouts` (a killed server seen only when the deadline passed).
- `soak_on_platform_beside_lost_cubes`: on_platform trials that started with two or more cubes
  lying off the platform by its edge (a falling cube can rest on such a pile at the platform's
  height); `by_outcome` gives the count for every outcome. `--check DIR` prints the figures the
  kept bags of a run give, without running one.
- `soak_trials_unchecked`: usable trials the checks could not judge: no s_true or s_next_true (the
  runner's ground-truth query failed), no ground truth in the bag, or no fault log (their bag
  lacks the rates status every randomize publishes).
Targets: 0 lost, 0 duplicated, 0 mislabeled, reaction under 5 s. --quick: 8 trials and one kill
of each; the full run 300 trials and three of each.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import rclpy  # noqa: E402
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor  # noqa: E402
from regrasp_cell_interfaces.msg import TrialEvent as TrialEventMsg  # noqa: E402

from regrasp_cell.bagio import read_campaign  # noqa: E402
from regrasp_cell.bagio.campaign import INDEX_FILE  # noqa: E402
from regrasp_cell.campaign.effects import GRIPPER_DRIVER, Resend  # noqa: E402
from regrasp_cell.campaign.errors import FAULT_OUTCOME  # noqa: E402
from regrasp_cell.campaign.ports import EventKind  # noqa: E402
from regrasp_cell.nodes.sim_world import FAULT_RATES_NAME, FAULTS_TOPIC  # noqa: E402
from regrasp_cell.regrasp.dataset import TRIALS_TOPIC  # noqa: E402
from regrasp_cell.regrasp.records import USABLE_OUTCOMES, Outcome  # noqa: E402
from regrasp_cell.regrasp.task import platform_edge  # noqa: E402
from regrasp_cell.ros.cell import (  # noqa: E402
    DDS_PROFILE_ENV,
    check_parameters,
    dds_profile,
    find_cell_file,
    group_command,
    load_cell,
)
from regrasp_cell.ros.domains import lease_domain  # noqa: E402
from regrasp_cell.ros.qos import EVENT_QOS  # noqa: E402
from regrasp_cell.ros.runner_node import EVENTS_TOPIC  # noqa: E402
from regrasp_cell.sim.scene import SceneConfig  # noqa: E402
from regrasp_cell.sim.world import FaultKind  # noqa: E402

CAMPAIGN = "soak"
RUNNER = "regrasp_runner"
SIM = "sim"
PERCEPTION = "pose_estimator"
RECORDER = "bag_recorder"
KILLED_GROUPS = (RUNNER, PERCEPTION, SIM)
GROUND_TRUTH_TOPIC = "/sim/ground_truth"
FAULT_RATES = {
    "fault_camera_drop_per_frame": 0.05,
    "fault_gripper_ignore_per_command": 0.03,
    "fault_nudge_per_trial": 0.1,
    "fault_slow_driver_per_command": 0.05,
    "fault_dropped_message_per_message": 0.005,
}
"""The soak's default rates (sim_world parameters): high, yet low enough that most trials end.
Beside processes that read /clock the world ticks whenever idle, some hundred /clock messages a
wall s, hence the low rate per message."""
IGNORED_COMMAND = f"sim_world/{FaultKind.GRIPPER_IGNORE}"
"""The fault that can make a trial's outcome without the action having been tried as recorded,
unless the runner sent the command again."""
CUBE_PERIOD_RAD = math.pi / 2  # a cube's state angle is defined up to a quarter turn
IN_HAND_MM = float(yaml.safe_load((REPO / "config" / "regrasp.yaml").read_text())[
    RUNNER]["ros__parameters"]["max_in_hand_offset_mm"])
"""A true cube farther than this from the hand centre is not in the hand (the runner's bound
for an in-hand estimate)."""
FAULT_WORDS = ("the clock stopped", "its server is gone")
"""How the runners' fault reasons begin (docs/nodes.md "Faults")."""
POLL_S = 0.1
RUNNER_RESTART_S = 1.0
STOP_GRACE_S = 15.0


@dataclass
class Group:
    """One process group of the cell, started and restarted by the bench."""

    name: str
    command: list[str]
    env: dict[str, str]
    log: Path
    process: subprocess.Popen | None = None
    starts: int = 0

    def start(self) -> None:
        with self.log.open("a") as out:
            self.process = subprocess.Popen(self.command, env=self.env, cwd=REPO, stdout=out,
                                            stderr=subprocess.STDOUT, start_new_session=True)
        self.starts += 1

    def poll(self) -> int | None:
        return None if self.process is None else self.process.poll()

    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def signal(self, signum: int) -> None:
        """Signal this group's own process group (it was started in a session of its own)."""
        if self.running():
            os.killpg(self.process.pid, signum)

    def stop(self) -> None:
        self.signal(signal.SIGINT)
        if self.process is None:
            return
        try:
            self.process.wait(timeout=STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            self.signal(signal.SIGKILL)
            self.process.wait()


@dataclass(frozen=True)
class Kill:
    """A planned SIGKILL of `group` `delay_s` wall s after the `after_trials`-th trial ended."""

    group: str
    after_trials: int
    delay_s: float


@dataclass
class KillDone:
    """A kill that was done (wall time, `time.time()`) and what followed it."""

    group: str
    wall_s: float
    trials_before: int
    fault_ended_s: float | None = None
    next_ended_s: float | None = None
    next_outcome: str = ""
    detected_s: float | None = None
    survived: bool = False


class EventWatch:
    """Receives /trial_events on the bench's domain and keeps each TRIAL_ENDED with its wall
    time of arrival."""

    def __init__(self, domain: int) -> None:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # as the cell's processes
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("soak_watch", context=self.context)
        self.ended: list[tuple[float, int, str]] = []
        self._lock = threading.Lock()
        self.node.create_subscription(TrialEventMsg, EVENTS_TOPIC, self._on_event, EVENT_QOS)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=POLL_S)
        except ExternalShutdownException:
            return

    def _on_event(self, msg: TrialEventMsg) -> None:
        if msg.kind == EventKind.TRIAL_ENDED and msg.campaign == CAMPAIGN:
            with self._lock:
                self.ended.append((time.time(), int(msg.trial_id), str(msg.outcome)))

    def snapshot(self) -> list[tuple[float, int, str]]:
        with self._lock:
            return list(self.ended)

    def close(self) -> None:
        self.context.try_shutdown()
        self._thread.join()
        self.node.destroy_node()


def plan_kills(rng: np.random.Generator, trials: int, per_group: int,
               max_delay_s: float) -> list[Kill]:
    """`per_group` kills of each killed group, in a drawn order, spread over the campaign: the
    n-th after about n / (kills + 1) of the trials (drawn within a third of the spacing)."""
    total = per_group * len(KILLED_GROUPS)
    spacing = (trials - 2) / max(1, total - 1)
    jitter = int(spacing // 3)
    slots = np.round(np.linspace(1, trials - 2, total)).astype(int)
    slots = np.clip(slots + rng.integers(-jitter, jitter + 1, size=total), 1, trials - 2)
    groups = [g for g in KILLED_GROUPS for _ in range(per_group)]
    rng.shuffle(groups)
    return [Kill(g, int(n), float(rng.uniform(0.0, max_delay_s)))
            for g, n in zip(groups, np.sort(slots), strict=True)]


def recorder_topics() -> list[str]:
    """The regrasp cell's recorder topics plus the ground truth the checks read."""
    config = yaml.safe_load((REPO / "config" / "regrasp.yaml").read_text())
    topics = list(config[RECORDER]["ros__parameters"]["topics"])
    return [*topics, f"{GROUND_TRUTH_TOPIC}:regrasp_cell_interfaces/msg/ObjectPoses"]


def make_groups(root: Path, logs: Path, domain: int, args: argparse.Namespace) -> dict[str, Group]:
    spec = load_cell(find_cell_file("regrasp"))
    overrides = {
        f"{RUNNER}.campaign": CAMPAIGN, f"{RUNNER}.trials": args.trials,
        f"{RUNNER}.seed": args.seed, f"{RUNNER}.show_progress": "false",
        f"{RECORDER}.bag_root": str(root),
        f"{RECORDER}.topics": "[" + ", ".join(recorder_topics()) + "]",
        **{f"sim_world.{name}": rate for name, rate in args.rates.items()},
    }
    if args.service_timeout_s is not None:
        overrides[f"{RUNNER}.service_timeout_s"] = args.service_timeout_s
    checked = check_parameters(spec, [f"{k}={v}" for k, v in overrides.items()])
    env = {DDS_PROFILE_ENV: str(dds_profile(spec)),
           **os.environ, "PYTHONPATH": str(REPO), "ROS_DOMAIN_ID": str(domain),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "RCUTILS_COLORIZED_OUTPUT": "0"}
    members: dict[str, list[Any]] = {}
    for node in spec.nodes:
        members.setdefault(node.group, []).append(node)
    return {name: Group(name, group_command(spec, nodes, checked), env, logs / f"{name}.log")
            for name, nodes in members.items()}


@dataclass
class Supervision:
    kills: list[KillDone] = field(default_factory=list)
    runner_exits: Counter = field(default_factory=Counter)
    complete: bool = False
    wall_s: float = 0.0


def supervise(groups: dict[str, Group], watch: EventWatch, kills: list[Kill],
              args: argparse.Namespace) -> Supervision:
    """Run the campaign to its end, killing and restarting groups as planned."""
    report = Supervision()
    started = time.monotonic()
    order = [RECORDER, SIM, PERCEPTION, RUNNER]
    for name in order:
        groups[name].start()
    restart_at: dict[str, float] = {}
    plan = list(kills)
    fire_at: float | None = None
    while time.monotonic() - started < args.timeout_s:
        now = time.monotonic()
        ended = watch.snapshot()
        runner = groups[RUNNER]
        code = runner.poll()
        if code == 0:
            report.complete = True
            break
        for name, group in groups.items():
            if group.poll() is not None and name not in restart_at:
                if name == RUNNER:
                    report.runner_exits[group.poll()] += 1
                delay = RUNNER_RESTART_S if name == RUNNER else args.restart_delay_s
                restart_at[name] = now + delay
        for name, due in list(restart_at.items()):
            if now >= due:
                groups[name].start()
                del restart_at[name]
        last = report.kills[-1].trials_before if report.kills else -1
        if (plan and fire_at is None and len(ended) >= plan[0].after_trials
                and len(ended) > last and not restart_at):
            fire_at = now + plan[0].delay_s  # a trial ended since the last kill: one runs
        if fire_at is not None and now >= fire_at and not restart_at:
            kill = plan.pop(0)
            fire_at = None
            groups[kill.group].signal(signal.SIGKILL)
            report.kills.append(KillDone(kill.group, time.time(), len(ended)))
            print(f"killed {kill.group} after {len(ended)} trials", file=sys.stderr)
        time.sleep(POLL_S)
    report.wall_s = time.monotonic() - started
    for name in reversed(order):
        groups[name].stop()
    ended = watch.snapshot()
    detections = fault_detections(groups[RUNNER].log)
    for kill in report.kills:
        after = [(t, outcome) for t, _, outcome in ended if t > kill.wall_s]
        kill.survived = bool(after)
        if after:
            kill.next_ended_s, kill.next_outcome = after[0][0] - kill.wall_s, after[0][1]
        faults = [t for t, outcome in after if outcome == FAULT_OUTCOME]
        kill.fault_ended_s = faults[0] - kill.wall_s if faults else None
        seen = [t for t in detections if t > kill.wall_s]
        kill.detected_s = seen[0] - kill.wall_s if seen else None
    return report


def fault_detections(log: Path) -> list[float]:
    """Wall times (the log's stamps) at which the runner reported a fault it detected."""
    times = []
    for line in log.read_text(errors="replace").splitlines():
        if f"[{RUNNER}]" in line and any(words in line for words in FAULT_WORDS):
            times.append(float(line.split("[", 2)[2].split("]", 1)[0]))
    return times


@dataclass
class Checks:
    trials: int = 0
    lost: list[int] = field(default_factory=list)
    duplicated: list[int] = field(default_factory=list)
    mislabeled: dict[int, str] = field(default_factory=dict)
    unverified: list[int] = field(default_factory=list)
    outcomes: Counter = field(default_factory=Counter)
    # per outcome, the trials that started with two or more cubes lying by the platform's edge
    beside_lost_cubes: Counter = field(default_factory=Counter)


def index_ids(folder: Path) -> list[int]:
    path = folder / INDEX_FILE
    if not path.exists():
        return []
    return [int(json.loads(line)["trial_id"]) for line in path.read_text().splitlines()
            if line.strip()]


def state_mismatch(measured: Any, truth: Any, tol_mm: float, tol_rad: float) -> str | None:
    """Why a measured state (x mm, y mm, angle rad) disagrees with the true one, or None."""
    m, t = np.asarray(measured, float), np.asarray(truth, float)
    d_mm = np.abs(m[:2] - t[:2])
    d_rad = abs(m[2] - t[2]) % CUBE_PERIOD_RAD
    d_rad = min(d_rad, CUBE_PERIOD_RAD - d_rad)
    if np.any(d_mm > tol_mm) or d_rad > tol_rad:
        return (f"{np.round(m, 3).tolist()} vs true {np.round(t, 3).tolist()}")
    return None


def cube_on_platform(poses: Any, scene: SceneConfig) -> bool:
    """Whether a cube rests on the platform (its centre over the top, not below it)."""
    platform = scene.platform
    cx, cy = platform.center_xy
    hx, hy, top = 0.5 * platform.size[0], 0.5 * platform.size[1], platform.size[2]
    margin = 0.5 * scene.cubes.size_m
    for name, pose in zip(poses.names, poses.poses, strict=True):
        p = pose.position
        if (name.startswith("cube") and abs(p.x - cx) <= hx + margin
                and abs(p.y - cy) <= hy + margin and top <= p.z <= top + 2 * scene.cubes.size_m):
            return True
    return False


def cubes_beside_edge(poses: Any, scene: SceneConfig) -> int:
    """Cubes lying off the platform by its regrasp edge (centres outside the top, within two
    cube sides of the edge face, at any height): lost cubes a falling cube can come to rest on."""
    edge = platform_edge(scene)
    half_length, side = 0.5 * edge.top_size_m[1], scene.cubes.size_m
    count = 0
    for name, pose in zip(poses.names, poses.poses, strict=True):
        p = edge.to_edge(np.array([pose.position.x, pose.position.y, pose.position.z]))
        if name.startswith("cube") and -2 * side <= p[0] < 0.0 and abs(p[1]) <= half_length + side:
            count += 1
    return count


def fault_stamp_ns(fault: Any) -> int:
    """The cell-clock stamp of a /sim/faults entry (its `sim_stamp_ns` value)."""
    values = {kv.key: kv.value for kv in fault.values}
    return int(values["sim_stamp_ns"])


def unanswered_ignores(ignored_ns: list[int], resends: list[tuple[int, Resend]]) -> list[int]:
    """The ignored gripper commands (their stamps) no recorded resend answered.

    In time order each ignore takes the first unused resend of the gripper driver stamped at
    or after it (the resend's event comes once its attempt answered); a taken resend that had
    no effect itself answers only when the next attempt of the same command was recorded too
    (else its command ended without effect: the trial would be a fault)."""
    gripper = sorted((t, r) for t, r in resends if r.driver == GRIPPER_DRIVER)
    used: set[int] = set()
    unanswered = []
    for ignored in sorted(ignored_ns):
        k = next((i for i, (t, _) in enumerate(gripper) if i not in used and t >= ignored), None)
        if k is None:
            unanswered.append(ignored)
            continue
        used.add(k)
        t, resend = gripper[k]
        if not resend.took_effect and not any(
                t2 >= t and r2.command == resend.command and r2.attempt == resend.attempt + 1
                for t2, r2 in gripper):
            unanswered.append(ignored)
    return unanswered


def check_trial(record: Any, truth: Any | None, faults: list[Any],
                resends: list[tuple[int, Resend]], tol_mm: float, tol_rad: float,
                scene: SceneConfig) -> tuple[str | None, bool]:
    """(why a usable trial is mislabeled or None, whether it could be checked: its s_true or
    its ground truth there, and its fault log, i.e. the rates every trial's randomize
    publishes). `resends`: (stamp ns, resend) of the trial's COMMAND_RESENT events."""
    outcome = Outcome(str(record.outcome))
    ignored = [fault_stamp_ns(f) for f in faults if f.name == IGNORED_COMMAND]
    if unanswered := unanswered_ignores(ignored, resends):
        return (f"{outcome}: fault log: {len(unanswered)} of {len(ignored)} ignored gripper "
                "commands without a resend that took effect"), True
    s_true = np.asarray(record.s_true, float)
    checked = bool(np.all(np.isfinite(s_true)))
    if checked and (why := state_mismatch(record.s, s_true, tol_mm, tol_rad)):
        return f"{outcome}: s {why}", True
    if outcome in (Outcome.GRASPED, Outcome.OUT_OF_PLANE):
        s_next_true = (np.full(3, np.nan) if record.s_next_true is None
                       else np.asarray(record.s_next_true, float))
        if s_next_true.size != 3 or not np.all(np.isfinite(s_next_true)):
            return None, False  # no ground truth at the look
        if (off_mm := math.hypot(*s_next_true[:2])) > IN_HAND_MM:
            return (f"{outcome}: no true cube in the hand (the nearest {off_mm:.0f} mm from "
                    "the hand centre)"), True
        if outcome is Outcome.GRASPED and (
                why := state_mismatch(record.s_next, s_next_true, tol_mm, tol_rad)):
            return f"{outcome}: s' {why}", True
        return None, checked and any(f.name == FAULT_RATES_NAME for f in faults)
    logged = any(f.name == FAULT_RATES_NAME for f in faults)
    if truth is None:
        return None, False
    on_platform = cube_on_platform(truth, scene)
    if (outcome is Outcome.ON_PLATFORM) != on_platform:
        return f"{outcome}: ground truth has {'a' if on_platform else 'no'} cube there", True
    return None, checked and logged


def trial_resends(trial: Any) -> list[tuple[int, Resend]]:
    """(stamp ns, resend) of a read trial's COMMAND_RESENT events."""
    return [(int(m.msg.stamp.sec) * 10**9 + int(m.msg.stamp.nanosec),
             Resend.from_detail(m.msg.reason))
            for m in trial.messages.get(EVENTS_TOPIC, [])
            if m.msg.kind == EventKind.COMMAND_RESENT]


def check_campaign(root: Path, trials: int, tol_mm: float, tol_rad: float) -> Checks:
    folder = root / CAMPAIGN
    ids = index_ids(folder)
    counts = Counter(ids)
    report = Checks(trials=len(counts))
    report.lost = [k for k in range(trials) if k not in counts]
    report.duplicated = sorted([k for k, n in counts.items() for _ in range(n - 1)]
                               + [k for k in counts if not 0 <= k < trials])
    if not folder.is_dir():
        return report
    read = read_campaign(folder, topics=[TRIALS_TOPIC, FAULTS_TOPIC, GROUND_TRUTH_TOPIC,
                                         EVENTS_TOPIC])
    for note in read.skipped:
        print(f"skipped: {note}", file=sys.stderr)
    scene = SceneConfig()
    for trial in read.trials:
        report.outcomes[trial.outcome] += 1
        truths = trial.messages.get(GROUND_TRUTH_TOPIC, [])
        if truths and cubes_beside_edge(truths[0].msg, scene) >= 2:
            report.beside_lost_cubes[trial.outcome] += 1
        record = trial.first(TRIALS_TOPIC)
        if record is None or str(record.outcome) not in USABLE_OUTCOMES:
            continue
        faults = [m.msg for m in trial.messages.get(FAULTS_TOPIC, [])]
        why, checked = check_trial(record, truths[-1].msg if truths else None, faults,
                                   trial_resends(trial), tol_mm, tol_rad, scene)
        if why is not None:
            report.mislabeled[trial.trial_id] = why
        elif not checked:
            report.unverified.append(trial.trial_id)
    return report


def parse_rates(items: list[str]) -> dict[str, float]:
    rates = dict(FAULT_RATES)
    for item in items:
        name, _, value = item.partition("=")
        if f"fault_{name}" not in FAULT_RATES:
            raise SystemExit(f"--rate: unknown fault rate {name!r} (known: "
                             f"{', '.join(n.removeprefix('fault_') for n in FAULT_RATES)})")
        rates[f"fault_{name}"] = float(value)
    return rates


def _s(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="8 trials, one kill of each group")
    parser.add_argument("--trials", type=int, default=None, help="campaign size (default 300)")
    parser.add_argument("--kills", type=int, default=None,
                        help="kills of each of runner, perception, sim (default 3; quick 1)")
    parser.add_argument("--seed", type=int, default=5, help="campaign and kill-plan seed")
    parser.add_argument("--rate", action="append", default=[], metavar="KIND_PER_X=P",
                        help="a fault rate, e.g. gripper_ignore_per_command=0 (repeatable)")
    parser.add_argument("--restart-delay-s", type=float, default=4.0,
                        help="wall s before a killed sim or perception group is restarted")
    parser.add_argument("--max-kill-delay-s", type=float, default=3.0,
                        help="a kill comes up to this many wall s into its trial")
    parser.add_argument("--service-timeout-s", type=float, default=None,
                        help="the runner's service_timeout_s (default: the cell's, 20; quick 6): "
                             "a call to a killed perception is lost and waits it out")
    parser.add_argument("--tol-mm", type=float, default=10.0,
                        help="largest |measured - true| position of s, s' that agrees (mm)")
    parser.add_argument("--tol-rad", type=float, default=0.2,
                        help="largest |measured - true| angle of s, s' that agrees (rad)")
    parser.add_argument("--timeout-s", type=float, default=None,
                        help="wall s after which the campaign is stopped (default 40 + 4/trial)")
    parser.add_argument("--keep", type=Path, default=None,
                        help="write bags and logs here instead of a temporary folder")
    parser.add_argument("--check", type=Path, default=None, metavar="DIR",
                        help="run nothing: check the bags a run kept in DIR (its --keep)")
    args = parser.parse_args()
    args.trials = args.trials or (8 if args.quick else 300)
    if args.check is not None:
        checks = check_campaign(args.check / "bags", args.trials, args.tol_mm, args.tol_rad)
        print_checks(checks)
        for figure, value, unit, extra in check_figures(checks):
            print(json.dumps({"figure": figure, "ours": value, "anchor": None, "unit": unit,
                              "ratio": None, "seed": args.seed, **extra}))
        return
    kills_each = args.kills if args.kills is not None else (1 if args.quick else 3)
    if args.quick and args.service_timeout_s is None:
        args.service_timeout_s = 6.0
    args.timeout_s = args.timeout_s or 40.0 + 4.0 * args.trials
    args.rates = parse_rates(args.rate)
    if args.trials < 2 + kills_each * len(KILLED_GROUPS):
        raise SystemExit(f"--trials must be at least {2 + kills_each * len(KILLED_GROUPS)} "
                         "for the kills to fall between trials")
    kills = plan_kills(np.random.default_rng([args.seed, 1]), args.trials, kills_each,
                       args.max_kill_delay_s)
    lease = lease_domain()
    with tempfile.TemporaryDirectory() as tmp:
        base = args.keep or Path(tmp)
        root, logs = base / "bags", base / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        groups = make_groups(root, logs, lease.domain_id, args)
        watch = EventWatch(lease.domain_id)
        try:
            run = supervise(groups, watch, kills, args)
        finally:
            for group in groups.values():
                group.stop()
            watch.close()
            lease.release()
        checks = check_campaign(root, args.trials, args.tol_mm, args.tol_rad)
    print(f"campaign {'complete' if run.complete else 'NOT complete'} in {run.wall_s:.1f} wall s;"
          f" outcomes {dict(checks.outcomes)}; runner exits {dict(run.runner_exits)}; "
          f"starts {({n: g.starts for n, g in groups.items()})}", file=sys.stderr)
    for kill in run.kills:
        print(f"kill {kill.group} after {kill.trials_before} trials: survived {kill.survived}; "
              f"wall s to: first fault reported {_s(kill.detected_s)}, next trial ended "
              f"{_s(kill.next_ended_s)} ({kill.next_outcome}), next fault trial ended "
              f"{_s(kill.fault_ended_s)}", file=sys.stderr)
    print_checks(checks)
    reactions = [k.fault_ended_s for k in run.kills if k.group == SIM]
    reaction = (max(reactions) if reactions and None not in reactions else None)
    seen = [k.next_ended_s for k in run.kills
            if k.group == PERCEPTION and k.next_outcome == FAULT_OUTCOME]
    timeouts = sum(k.group == PERCEPTION and k.next_outcome == str(Outcome.TIMEOUT)
                   for k in run.kills)
    for figure, value, unit, extra in (
        *check_figures(checks),
        ("soak_kills_survived", sum(k.survived for k in run.kills), "kills", {}),
        ("soak_stall_reaction_s", None if reaction is None else round(reaction, 2), "s", {}),
        ("soak_perception_reaction_s", round(max(seen), 2) if seen else None, "s",
         {"timeouts": timeouts}),
    ):
        print(json.dumps({"figure": figure, "ours": value, "anchor": None, "unit": unit,
                          "ratio": None, "kills": len(run.kills), "seed": args.seed, **extra}))


def print_checks(checks: Checks) -> None:
    for trial_id, why in sorted(checks.mislabeled.items()):
        print(f"mislabeled trial {trial_id}: {why}", file=sys.stderr)
    if checks.lost or checks.duplicated or checks.unverified:
        print(f"lost {checks.lost}; duplicated {checks.duplicated}; usable but not checkable "
              f"against ground truth {checks.unverified}", file=sys.stderr)


def check_figures(checks: Checks) -> list[tuple[str, int, str, dict]]:
    """The figures the bags alone give: (figure, value, unit, extra fields)."""
    beside = {"by_outcome": {str(k): v for k, v in sorted(checks.beside_lost_cubes.items())},
              "outcomes": {str(k): v for k, v in sorted(checks.outcomes.items())}}
    return [
        ("soak_trials", checks.trials, "trials", {}),
        ("soak_trials_lost", len(checks.lost), "trials", {}),
        ("soak_trials_duplicated", len(checks.duplicated), "trials", {}),
        ("soak_trials_mislabeled", len(checks.mislabeled), "trials", {}),
        ("soak_trials_unchecked", len(checks.unverified), "trials", {}),
        ("soak_on_platform_beside_lost_cubes",
         checks.beside_lost_cubes[str(Outcome.ON_PLATFORM)], "trials", beside),
    ]


if __name__ == "__main__":
    main()

"""demo_campaign: a stand-in trial runner that exercises the recording pipeline end to end.

Until the simulated cell's trial runner exists, this node plays a campaign of synthetic trials:
each trial publishes TRIAL_STARTED, a noisy point cloud of a 50 mm cube, a pose estimate and
TRIAL_ENDED with a seeded random outcome. It resumes from the recorder's index, shows a progress
bar, and at the end reads the campaign back and writes `report.md` next to the bags.

Publishes: `/trial_events` (regrasp_cell_interfaces/msg/TrialEvent),
`/demo/cloud` (sensor_msgs/msg/PointCloud2, frame `world`),
`/demo/cube_pose` (geometry_msgs/msg/PoseStamped, frame `world`).
Uses: `/bag_recorder/get_index` (regrasp_cell_interfaces/srv/GetCampaignIndex).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.clock import Clock, ClockType
from regrasp_cell_interfaces.msg import TrialEvent
from regrasp_cell_interfaces.srv import GetCampaignIndex
from sensor_msgs.msg import PointCloud2
from tqdm import tqdm

from regrasp_cell.bagio import campaign_folder
from regrasp_cell.bagio.reader import read_campaign
from regrasp_cell.ros.conversions import cloud_from_points, pose_stamped
from regrasp_cell.ros.main import request_shutdown, run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.qos import EVENT_QOS, SNAPSHOT_QOS

CUBE_SIZE_M = 0.05
OUTCOMES = ("grasped", "dropped_on_platform", "lost")


def cube_surface_points(rng: np.random.Generator, n: int, noise_m: float) -> np.ndarray:
    """Points on the surface of a 50 mm cube at the origin, with Gaussian noise (m)."""
    face = rng.integers(0, 6, n)
    uv = rng.uniform(-CUBE_SIZE_M / 2, CUBE_SIZE_M / 2, (n, 2))
    points = np.empty((n, 3))
    axis = face // 2
    sign = np.where(face % 2 == 0, 1.0, -1.0)
    for a in range(3):
        others = [b for b in range(3) if b != a]
        rows = axis == a
        points[rows, a] = sign[rows] * CUBE_SIZE_M / 2
        points[np.ix_(rows, others)] = uv[rows]
    return points + rng.normal(0.0, noise_m, points.shape)


@dataclass(frozen=True)
class DemoConfig:
    campaign: str = param("demo", "campaign name: folder under the recorder's bag root")
    bag_root: str = param("bags", "the recorder's bag root, read back for the report")
    trials: int = param(20, "campaign size; a resumed campaign runs up to this many trials")
    seed: int = param(0, "campaign seed; trial k uses seed + k")
    points_per_cloud: int = param(2000, "points in each synthetic cloud")
    noise_m: float = param(0.0015, "Gaussian noise of the synthetic cloud (m)")
    trial_period_s: float = param(0.02, "wall seconds between trials")
    recorder_timeout_s: float = param(20.0, "wall seconds to wait for the recorder")
    show_progress: bool = param(True, "progress bar on stderr")

    def __post_init__(self) -> None:
        if self.trials < 0:
            raise ValueError(f"parameter 'trials' must be >= 0, got {self.trials}")
        if self.points_per_cloud < 1:
            raise ValueError("parameter 'points_per_cloud' must be >= 1")


class DemoCampaign(CellNode):
    """Plays synthetic trials and stops its cell when they are all recorded."""

    config_type = DemoConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("demo_campaign", **node_kwargs)
        self.config = declare_config(self, self.config_type)
        self._events = self.create_publisher(TrialEvent, "/trial_events", EVENT_QOS)
        self._clouds = self.create_publisher(PointCloud2, "/demo/cloud", SNAPSHOT_QOS)
        self._poses = self.create_publisher(PoseStamped, "/demo/cube_pose", EVENT_QOS)
        self._index = self.create_client(GetCampaignIndex, "/bag_recorder/get_index")
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._next_trial: int | None = None
        self._pending_call: Any = None
        self._finishing = False
        self._started = time.monotonic()
        self._progress: tqdm | None = None
        self.report_path: Path | None = None
        self._timer = self.create_timer(self.config.trial_period_s, self._tick, clock=self._steady)

    def _ask_index(self) -> None:
        if self._pending_call is None and self._index.service_is_ready():
            self._pending_call = self._index.call_async(
                GetCampaignIndex.Request(campaign=self.config.campaign)
            )

    def _recorded(self) -> int | None:
        """The recorder's next trial id once its answer arrived, else None (asks again)."""
        if self._pending_call is not None and self._pending_call.done():
            result, self._pending_call = self._pending_call.result(), None
            if result is not None and result.success:
                return int(result.next_trial_id)
        self._ask_index()
        return None

    def _subscribers_ready(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in (self._events, self._clouds))

    def _tick(self) -> None:
        if time.monotonic() - self._started > self.config.recorder_timeout_s and (
            self._next_trial is None or self._finishing
        ):
            self.get_logger().error("the bag recorder did not answer in time; stopping")
            request_shutdown(self)
            return
        if self._next_trial is None:
            recorded = self._recorded()
            if recorded is None or not self._subscribers_ready():
                return
            self._next_trial = recorded
            if recorded:
                self.get_logger().info(f"resuming {self.config.campaign} at trial {recorded}")
            self._progress = tqdm(
                total=self.config.trials,
                initial=min(recorded, self.config.trials),
                desc=f"campaign {self.config.campaign}",
                unit="trial",
                disable=not self.config.show_progress,
                file=sys.stderr,
            )
            return
        if not self._finishing and self._next_trial < self.config.trials:
            self._run_trial(self._next_trial)
            self._next_trial += 1
            self._progress.update(1)
            return
        if not self._finishing:
            self._finishing = True
            self._started = time.monotonic()
            self._publish_event(self._next_trial, TrialEvent.CAMPAIGN_ENDED, "done", "", 0)
        recorded = self._recorded()
        if recorded is not None and recorded >= self.config.trials:
            self._progress.close()
            self._write_report()
            request_shutdown(self)

    def _publish_event(self, trial: int, kind: int, state: str, outcome: str, seed: int) -> None:
        self._events.publish(
            TrialEvent(
                stamp=self.get_clock().now().to_msg(),
                cell="demo",
                campaign=self.config.campaign,
                trial_id=trial,
                kind=kind,
                state=state,
                outcome=outcome,
                seed=seed,
            )
        )

    def _run_trial(self, trial: int) -> None:
        seed = self.config.seed + trial
        rng = np.random.default_rng(seed)
        self._publish_event(trial, TrialEvent.TRIAL_STARTED, "start", "", seed)
        T_world_cube = np.eye(4)
        T_world_cube[:3, 3] = [0.5 + rng.normal(0, 0.01), rng.normal(0, 0.01), 0.025]
        points = cube_surface_points(rng, self.config.points_per_cloud, self.config.noise_m)
        stamp = self.get_clock().now().to_msg()
        self._clouds.publish(cloud_from_points(points + T_world_cube[:3, 3], "world", stamp))
        self._poses.publish(pose_stamped(T_world_cube, "world", stamp))
        outcome = OUTCOMES[int(rng.choice(3, p=[0.8, 0.15, 0.05]))]
        self._publish_event(trial, TrialEvent.TRIAL_ENDED, "done", outcome, seed)

    def _write_report(self) -> None:
        folder = campaign_folder(self.config.bag_root, self.config.campaign)
        read = read_campaign(folder)
        counts: dict[str, int] = {}
        messages = 0
        for trial in read.trials:
            counts[trial.outcome] = counts.get(trial.outcome, 0) + 1
            messages += sum(len(v) for v in trial.messages.values())
        lines = [
            f"# Demo campaign `{self.config.campaign}`",
            "",
            f"- trials read back: {len(read.trials)} of {self.config.trials}",
            f"- messages read back: {messages}",
            f"- bags skipped as unreadable: {len(read.skipped)}",
            "",
            "| outcome | trials |",
            "|---|---|",
            *[f"| {name} | {count} |" for name, count in sorted(counts.items())],
            "",
        ]
        self.report_path = folder / "report.md"
        self.report_path.write_text("\n".join(lines))
        print("\n".join(lines))
        print(f"report: {self.report_path}")


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: DemoCampaign(), args)

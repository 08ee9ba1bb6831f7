"""sim_world: owns the simulated cell (`regrasp_cell.sim.cell.build_cell`), steps its physics
and publishes sim time.

Physics advances in ticks of up to `steps_per_tick` fixed steps; a tick ends early after the
step at which a move or gripper command finished, so its driver answers at once. With
`step_when_idle` (the default) the process's spin loop ticks whenever no other callback of the
process is ready (`regrasp_cell.ros.executor.CellExecutor`): a request, its answer and the next
command between nodes of one process take no simulated time. Otherwise a steady-clock timer
ticks every `tick_period_s` (0 = as fast as the executor allows). Both can be throttled to
`real_time_factor`.

The rule of `tick_on_demand` (the default): an idle tick happens only while simulated time is
awaited, i.e. a driver's command runs (it waits for the next physics step) or a node of the
process has a live timer on the simulated clock (a sleep or a timeout in sim seconds), or /clock
has readers in other processes (whose waits cannot be seen; then the world ticks whenever
idle, as without the rule). While every node waits on the wall clock (start-up and discovery,
the bag recorder, a server-ready poll) the world holds still: otherwise it ran for however many
idle passes the machine's load allowed, and the same campaign, run idle and beside two CPU
busy-loops, began its first trial at 2.4 and at 0 sim s. So ticks start and end at command
boundaries and requests, and a campaign in one process is a function of its seed and
configuration (`bench/reproducibility.py`).

Faults drawn at the `fault_*` rates (`regrasp_cell.sim.world.FaultConfig`, all 0 by default:
nothing is drawn) come from a stream seeded by the world's seed and reseeded by every reset and
randomize, i.e. by each trial's seed: camera frames dropped, gripper commands ignored, a nudge
of the cube in play at a drawn sim time of the trial, a driver command whose answer is held
`fault_slow_driver_delay_s` wall s (no physics step meanwhile: the simulated clock stands
still, as when a driver's process is slow), and /clock or /sim/ground_truth messages not
published. Every fault that takes effect, drawn or requested through `~/inject_fault`, is
logged and published on /sim/faults.

After every tick the world's time is published on /clock, so every node with `use_sim_time`
runs on simulated time. The cell is registered in-process
(`regrasp_cell.nodes.sim_hardware`) under `world_name` for the driver nodes, which must run in
this process.

Publishes: `/clock` (rosgraph_msgs/msg/Clock, after every tick),
`/sim/ground_truth` (regrasp_cell_interfaces/msg/ObjectPoses, every `ground_truth_period` of
sim time; for evaluation and recording only), `/sim/world_info`
(regrasp_cell_interfaces/msg/WorldInfo, latched, republished after every reset),
`/sim/faults` (diagnostic_msgs/msg/DiagnosticStatus: one WARN `sim_world/<kind>` per fault
that took effect; one OK `sim_world/fault_rates` with the rates and seed at start and after
every reset and randomize).
Serves: `~/reset` (ResetWorld), `~/randomize` (RandomizeWorld: a trial's hidden parameters, in
place), `~/spawn` (SpawnObject), `~/remove` (RemoveObject),
`~/inject_fault` (InjectFault), `~/get_object_poses` (GetObjectPoses).
Subscribes: nothing (besides /clock through use_sim_time).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.clock import Clock as RclpyClock
from rclpy.clock import ClockType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from regrasp_cell_interfaces.msg import ObjectPoses, WorldInfo
from regrasp_cell_interfaces.srv import (
    GetObjectPoses,
    InjectFault,
    RandomizeWorld,
    RemoveObject,
    ResetWorld,
    SpawnObject,
)
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Header

from regrasp_cell.nodes.sim_hardware import (
    SimHardware,
    SimRateHook,
    commands_running,
    pose_arrays,
    pose_msg,
    positive_or_default,
    rate_period_ns,
    register_world,
    unregister_world,
)
from regrasp_cell.ros.cell import config_dirs
from regrasp_cell.ros.conversions import stamp_from_ns
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.qos import COMMAND_QOS, LATCHED_QOS
from regrasp_cell.ros.services import guarded
from regrasp_cell.sim.cell import build_cell
from regrasp_cell.sim.errors import SimError
from regrasp_cell.sim.reality_gap import load_reality_gap
from regrasp_cell.sim.scene import load_scene
from regrasp_cell.sim.world import FaultConfig, FaultEvent

FAULTS_TOPIC = "/sim/faults"
FAULT_RATES_NAME = "sim_world/fault_rates"
SLOW_DRIVER_TARGET = "driver"
"""Target of a slow_driver fault: the arm's and the gripper's commands are not told apart."""

CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""Reliable depth 1: matches rclpy's best-effort TimeSource subscription and reliable ones."""


@dataclass(frozen=True)
class SimWorldConfig:
    world_name: str = param("cell", "registry name the driver nodes look the world up by")
    scene: str = param(
        "",
        "scene config: a YAML mapping (string) or the path of a YAML file, read with "
        "scene_config_from_dict; empty = SceneConfig defaults",
    )
    seed: int = param(0, "seed of the hidden 'real world' parameters at start")
    reality_gap: str = param(
        "", "declared reality gap (regrasp_cell.sim.reality_gap): a YAML file's path (e.g. "
        "reality_gap.yaml) or a YAML mapping; empty = none, the world as the scene config says"
    )
    reality_gap_seed: int = param(
        0, "the campaign's seed of the reality gap's fixed errors (calibration, per-cube centre "
        "of mass): one draw per campaign, kept through resets and randomizations"
    )
    randomize: bool = param(True, "draw hidden parameters from the seed (false: nominal world)")
    tick_period_s: float = param(
        0.0, "steady-clock period of the physics timer with step_when_idle false (wall s); "
        "0 = as fast as possible"
    )
    steps_per_tick: int = param(
        48, "most fixed physics steps per tick (a tick ends early when a move or gripper "
        "command finishes)"
    )
    step_when_idle: bool = param(
        True, "tick whenever no other callback of the process is ready, so message hops "
        "between its nodes take no simulated time (false: a timer every tick_period_s)"
    )
    tick_on_demand: bool = param(
        True, "with step_when_idle: tick only while a node of the process waits on simulated "
        "time (a timer on the sim clock, a driver's running command) or /clock has readers in "
        "other processes, so no sim time passes during waits on the wall clock and a campaign "
        "does not depend on the machine's load (false: tick whenever idle)"
    )
    real_time_factor: float = param(
        0.0, "upper bound on sim seconds per wall second; 0 = unlimited"
    )
    ground_truth_rate_hz: float = param(10.0, "rate of /sim/ground_truth in sim time (Hz)")
    sleep_threshold: float = param(
        0.0, "free objects at rest for 2 s sleep (are not integrated until touched) below this "
        "Bullet motion measure, the sum of squared velocities (m2/s2, rad2/s2; 1e-6 is about "
        "1 mm/s); 0 = never: cheaper physics steps with resting objects"
    )
    tactile_hand_pose: list[float] = param(
        [],
        "add the four-finger tactile hand at this world pose: x y z qx qy qz qw (m); "
        "empty = no hand",
    )
    tactile_hand: bool = param(
        True, "add the tactile hand at tactile_hand_pose (false: none, e.g. in a cell without "
        "its driver: the parked hand triples the cost of a physics step)"
    )
    fault_camera_drop_per_frame: float = param(
        0.0, "probability that a camera frame of a capture is dropped (fault injection)",
        runtime=True
    )
    fault_gripper_ignore_per_command: float = param(
        0.0, "probability that a gripper command is acknowledged but ignored (fault injection)",
        runtime=True
    )
    fault_nudge_per_trial: float = param(
        0.0, "probability that a trial (a randomize or reset) has one nudge of the cube in play "
        "(the free object nearest the platform edge) at a sim time drawn in "
        "fault_nudge_window_s (fault injection)",
        runtime=True
    )
    fault_slow_driver_per_command: float = param(
        0.0, "probability that an arm or gripper command's answer is held "
        "fault_slow_driver_delay_s wall s, no physics stepping meanwhile (fault injection)",
        runtime=True
    )
    fault_dropped_message_per_message: float = param(
        0.0, "probability that a /clock (after a tick) or /sim/ground_truth message is not "
        "published (fault injection)",
        runtime=True
    )
    fault_nudge_distance_m: float = param(0.01, "horizontal displacement of a drawn nudge (m)")
    fault_nudge_window_s: float = param(
        20.0, "a drawn nudge comes this many sim s after the trial's randomize at most (sim s)"
    )
    fault_slow_driver_delay_s: float = param(
        1.0, "how long a slow driver's answer is held (wall s; over the runners' clock_stall_s "
        "it is a fault they detect)"
    )
    fault_gripper_dead_from_command: int = param(
        -1, "scripted fault: the gripper ignores every command from this one on (0-based count "
        "of the world's gripper commands), a hand that dies mid-campaign; -1 = never"
    )

    def fault_config(self) -> FaultConfig:
        """The world's fault rates and sizes (ValueError naming the parameter)."""
        values = {name: getattr(self, f"fault_{name}") for name in (
            *FaultConfig.RATES, "nudge_distance_m", "nudge_window_s", "slow_driver_delay_s",
            "gripper_dead_from_command")}
        try:
            return FaultConfig(**values)
        except ValueError as error:
            raise ValueError(f"parameter fault_{error}") from None

    def __post_init__(self) -> None:
        if not self.world_name:
            raise ValueError("parameter 'world_name' must be non-empty")
        if self.seed < 0:
            raise ValueError(f"parameter 'seed' must be >= 0, got {self.seed}")
        if self.reality_gap_seed < 0:
            raise ValueError(
                f"parameter 'reality_gap_seed' must be >= 0, got {self.reality_gap_seed}")
        if not (math.isfinite(self.tick_period_s) and self.tick_period_s >= 0):
            raise ValueError(f"parameter 'tick_period_s' must be >= 0, got {self.tick_period_s}")
        if self.step_when_idle and self.tick_period_s > 0:
            raise ValueError("parameter 'tick_period_s' must be 0 with step_when_idle "
                             f"(got {self.tick_period_s}): idle ticks have no period")
        if self.steps_per_tick < 1:
            raise ValueError(f"parameter 'steps_per_tick' must be >= 1, got {self.steps_per_tick}")
        if not (math.isfinite(self.real_time_factor) and self.real_time_factor >= 0):
            raise ValueError(
                f"parameter 'real_time_factor' must be >= 0, got {self.real_time_factor}"
            )
        rate_period_ns(self.ground_truth_rate_hz, "ground_truth_rate_hz")
        if not (math.isfinite(self.sleep_threshold) and self.sleep_threshold >= 0):
            raise ValueError(
                f"parameter 'sleep_threshold' must be >= 0, got {self.sleep_threshold}"
            )
        if self.tactile_hand_pose:
            v = np.asarray(self.tactile_hand_pose, float)
            if v.shape != (7,) or not np.all(np.isfinite(v)) or np.linalg.norm(v[3:]) < 1e-9:
                raise ValueError(
                    "parameter 'tactile_hand_pose' must be 7 finite numbers x y z qx qy qz qw "
                    f"with a non-zero quaternion, got {self.tactile_hand_pose!r}"
                )
        self.fault_config()


class SimWorldNode(CellNode):
    """The simulator process's world: physics ticks, /clock, ground truth and world services."""

    config_type = SimWorldConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("sim_world", **node_kwargs)
        self.config = declare_config(self, self.config_type)
        cfg = self.config
        scene = load_scene(cfg.scene, config_dirs())
        self._seed = int(cfg.seed)
        self._randomized = bool(cfg.randomize)
        hand_pose = cfg.tactile_hand_pose if cfg.tactile_hand and cfg.tactile_hand_pose else None
        gap_config = load_reality_gap(cfg.reality_gap, config_dirs())
        gap = (None if gap_config is None else
               gap_config.draw(cfg.reality_gap_seed, [c.name for c in scene.cameras],
                               {c.name: c.T_world_camera() for c in scene.cameras}))
        self.cell = build_cell(scene, seed=self._seed, nominal=not self._randomized,
                               sleep_threshold=cfg.sleep_threshold, hand_pose=hand_pose,
                               reality_gap=gap)
        self.world = self.cell.world
        self.physics = self.cell.physics
        self.world.configure_faults(cfg.fault_config())
        self.world.fault_listener = self._on_fault_event
        self._held_until_s = 0.0
        self._command_ran = False
        try:
            self.hardware: SimHardware = register_world(cfg.world_name, self.cell)
        except ValueError:
            self.cell.close()
            raise
        self._clock_pub = self.create_publisher(Clock, "/clock", CLOCK_QOS)
        self._truth_pub = self.create_publisher(ObjectPoses, "/sim/ground_truth", COMMAND_QOS)
        self._info_pub = self.create_publisher(WorldInfo, "/sim/world_info", LATCHED_QOS)
        self._faults_pub = self.create_publisher(DiagnosticStatus, FAULTS_TOPIC, COMMAND_QOS)
        self._truth_hook = SimRateHook(
            self.physics, rate_period_ns(cfg.ground_truth_rate_hz, "ground_truth_rate_hz"),
            self._publish_ground_truth, "sim_world_ground_truth", self._truth_pub,
        )
        self.create_service(ResetWorld, "~/reset", guarded(self, self._on_reset))
        self.create_service(RandomizeWorld, "~/randomize", guarded(self, self._on_randomize))
        self.create_service(SpawnObject, "~/spawn", guarded(self, self._on_spawn))
        self.create_service(RemoveObject, "~/remove", guarded(self, self._on_remove))
        self.create_service(InjectFault, "~/inject_fault", guarded(self, self._on_fault))
        self.create_service(
            GetObjectPoses, "~/get_object_poses", guarded(self, self._on_get_poses)
        )
        self._anchor()
        self._publish_clock()
        self._publish_world_info()
        self._publish_fault_rates()
        self.on_idle: Callable[[bool], float | None] | None = None
        """Called by `CellExecutor` when the process is idle (with `step_when_idle`)."""
        if cfg.step_when_idle:
            self.on_idle = self._idle_tick
        else:
            steady = RclpyClock(clock_type=ClockType.STEADY_TIME)
            self.create_timer(cfg.tick_period_s, self._tick, clock=steady)
        self.get_logger().info(
            f"world {cfg.world_name!r}: seed {self._seed}, "
            f"{'randomized' if self._randomized else 'nominal'}, objects {self.world.object_names}"
            + ("" if gap is None else f", reality gap drawn from seed {cfg.reality_gap_seed}")
        )

    # ------------------------------------------------------------------------- stepping
    def _anchor(self) -> None:
        self._wall0 = time.monotonic()
        self._sim0 = self.physics.time_s

    def _idle_tick(self, awaited: bool) -> float | None:
        """A tick unless `tick_on_demand` and nothing waits on simulated time (`awaited`: some
        node's sim-clock timer, or readers elsewhere; or a driver's command runs): then None."""
        if self.config.tick_on_demand and not (awaited or commands_running(self.physics)):
            return None
        return self._tick()

    def _tick(self) -> float:
        """One tick; returns the wall seconds until the next is due (0 unless throttled or a
        slow driver's answer is held)."""
        held_s = self._slow_driver_hold_s()
        if held_s > 0:
            return held_s
        rtf = self.config.real_time_factor
        if rtf > 0:
            ahead = (self.physics.time_s - self._sim0) - rtf * (time.monotonic() - self._wall0)
            if ahead > 0:
                return ahead / rtf
            if ahead < -self.config.steps_per_tick * self.physics.dt:
                self._anchor()  # fell behind (a long callback): go on at rtf, do not catch up
        self.physics.tick(self.config.steps_per_tick)
        self.world.fire_due_nudge()
        if not self.world.take_message_drop("/clock"):
            self._publish_clock()
        return 0.0

    def _slow_driver_hold_s(self) -> float:
        """Wall s left of a slow driver's hold; a command that starts now may begin one."""
        now = time.monotonic()
        if now < self._held_until_s:
            return self._held_until_s - now
        running = commands_running(self.physics)
        starting, self._command_ran = running and not self._command_ran, running
        if starting and self.world.take_slow_driver(SLOW_DRIVER_TARGET):
            delay_s = self.world.fault_config.slow_driver_delay_s
            self._held_until_s = now + delay_s
            return delay_s
        return 0.0

    def time_ns(self) -> int:
        return self.hardware.time_ns()

    def _stamp(self) -> Any:
        return stamp_from_ns(self.hardware.time_ns())

    def _publish_clock(self) -> None:
        self._clock_pub.publish(Clock(clock=self._stamp()))

    def _publish_ground_truth(self) -> None:
        if self.world.take_message_drop("/sim/ground_truth"):
            return
        names, poses = [], []
        for name, (pos, q) in self.world.ground_truth_poses().items():
            names.append(name)
            poses.append(pose_msg(pos, q))
        self._truth_pub.publish(
            ObjectPoses(header=Header(stamp=self._stamp(), frame_id="world"), names=names,
                        poses=poses)
        )

    def _on_fault_event(self, event: FaultEvent) -> None:
        """Log and publish a fault that took effect (its sim stamp in the cell clock)."""
        stamp_ns = self.hardware.time_ns() + event.time_ns - self.physics.time_ns
        how = "drawn" if event.drawn else "requested"
        self.get_logger().warning(
            f"fault {event.kind} #{event.count} ({how}): {event.target}: {event.detail}")
        self._faults_pub.publish(DiagnosticStatus(
            level=DiagnosticStatus.WARN, name=f"sim_world/{event.kind}",
            message=f"{event.target}: {event.detail}", hardware_id=self.config.world_name,
            values=_key_values({"kind": str(event.kind), "target": event.target,
                                "sim_stamp_ns": stamp_ns, "count": event.count,
                                "drawn": event.drawn, "seed": self._seed})))

    def apply_runtime_config(self, old: SimWorldConfig, new: SimWorldConfig) -> None:
        """`ros2 param set` of a fault rate: drawn from now on, and published (recorded)."""
        self.world.configure_faults(new.fault_config())
        self._publish_fault_rates()

    def _publish_fault_rates(self) -> None:
        """The fault configuration and the seed of its stream, recorded with each trial."""
        fault_config = self.world.fault_config
        values = {**fault_config.rates(), "nudge_distance_m": fault_config.nudge_distance_m,
                  "nudge_window_s": fault_config.nudge_window_s,
                  "slow_driver_delay_s": fault_config.slow_driver_delay_s, "seed": self._seed,
                  "sim_stamp_ns": self.hardware.time_ns()}
        self._faults_pub.publish(DiagnosticStatus(
            level=DiagnosticStatus.OK, name=FAULT_RATES_NAME, message="fault rates",
            hardware_id=self.config.world_name, values=_key_values(values)))

    def hidden_params_json(self) -> str:
        """The trial's hidden parameters; with a reality gap also its draw (key
        `reality_gap`), so every trial's record holds the campaign's calibration errors."""
        hidden = self.world.hidden.to_dict()
        if self.world.reality_gap is not None:
            hidden["reality_gap"] = self.world.reality_gap.to_dict()
        return json.dumps(hidden, sort_keys=True)

    def _publish_world_info(self) -> None:
        self._info_pub.publish(
            WorldInfo(
                header=Header(stamp=self._stamp(), frame_id="world"),
                seed=self._seed,
                randomized=self._randomized,
                hidden_params_json=self.hidden_params_json(),
            )
        )

    # ------------------------------------------------------------------------- services
    def _on_reset(self, request: ResetWorld.Request, response: ResetWorld.Response) -> Any:
        seed = int(request.seed)
        if seed >= 2**63:
            raise ValueError(f"seed must be < 2**63, got {seed}")
        hw = self.hardware
        hw.advance_epoch()
        self.cell.reset(seed, nominal=not request.randomize)
        self._seed, self._randomized = seed, bool(request.randomize)
        hw.notify_reset()
        self._anchor()
        self._publish_clock()
        self._publish_world_info()
        self._publish_fault_rates()
        response.success = True
        response.message = f"reset with seed {seed}"
        response.hidden_params_json = self.hidden_params_json()
        return response

    def _on_randomize(
        self, request: RandomizeWorld.Request, response: RandomizeWorld.Response
    ) -> Any:
        seed = int(request.seed)
        if seed >= 2**63:
            raise ValueError(f"seed must be < 2**63, got {seed}")
        self.cell.rerandomize(seed)
        self._seed = seed
        self._publish_world_info()
        self._publish_fault_rates()
        response.success = True
        response.message = f"hidden parameters drawn from seed {seed}"
        response.hidden_params_json = self.hidden_params_json()
        return response

    def _on_spawn(self, request: SpawnObject.Request, response: SpawnObject.Response) -> Any:
        pos, q = pose_arrays(request.pose, "pose")
        scale = positive_or_default(request.scale, 1.0, "scale")
        kind = request.kind
        if not kind:
            raise ValueError("kind must be a catalog object name, got ''")
        overrides: dict[str, float] = {}
        if scale != 1.0:
            if kind == "cube":
                overrides["size_m"] = self.world.hidden.object_size_m * scale
            else:
                overrides["scale"] = self.world.hidden.object_size_scale * scale
        try:
            name = self.world.spawn(kind, pos, q, name=request.name or None, **overrides)
        except SimError as error:
            raise ValueError(f"kind {kind!r}: {error}") from None
        response.success, response.name = True, name
        response.message = f"spawned {kind} as {name}"
        return response

    def _on_remove(self, request: RemoveObject.Request, response: RemoveObject.Response) -> Any:
        try:
            self.world.remove(request.name)
        except SimError as error:
            raise ValueError(f"name: {error}") from None
        response.success, response.message = True, f"removed {request.name}"
        return response

    def _on_fault(self, request: InjectFault.Request, response: InjectFault.Response) -> Any:
        try:
            if request.kind == InjectFault.Request.CAMERA_DROP:
                self.world.inject_camera_drop(request.target or None)
                what = f"next frame of {request.target or 'every camera'} dropped"
            elif request.kind == InjectFault.Request.GRIPPER_IGNORE:
                count = int(request.count) or 1
                self.world.inject_gripper_ignore(count)
                what = f"next {count} gripper command(s) ignored"
            elif request.kind == InjectFault.Request.NUDGE:
                d = request.displacement_m
                disp = np.array([d.x, d.y, d.z], float)
                if not np.all(np.isfinite(disp)):
                    raise ValueError(f"displacement_m must be finite, got {disp.tolist()}")
                if not request.target:
                    raise ValueError("target must name the object to nudge, got ''")
                self.world.nudge(request.target, disp)
                what = f"{request.target} nudged by {disp.tolist()} m"
            else:
                raise ValueError(f"kind must be CAMERA_DROP, GRIPPER_IGNORE or NUDGE, got "
                                 f"{request.kind}")
        except SimError as error:
            raise ValueError(f"target: {error}") from None
        response.success, response.message = True, what
        return response

    def _on_get_poses(
        self, request: GetObjectPoses.Request, response: GetObjectPoses.Response
    ) -> Any:
        names = list(request.names) or self.world.object_names
        poses = []
        for name in names:
            try:
                pos, q = self.world.pose(name)
            except SimError as error:
                raise ValueError(f"names: {error}") from None
            poses.append(pose_msg(pos, q))
        response.success = True
        response.header = Header(stamp=self._stamp(), frame_id="world")
        response.names, response.poses = names, poses
        return response

    def destroy_node(self) -> None:
        self._truth_hook.remove()
        unregister_world(self.config.world_name)
        self.cell.close()
        super().destroy_node()


def _key_values(values: dict[str, Any]) -> list[KeyValue]:
    return [KeyValue(key=key, value=str(value)) for key, value in values.items()]


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: SimWorldNode(), args)

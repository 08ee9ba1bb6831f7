"""Test doubles of the haptic cell's ports (`haptic_explore.trials.HapticPorts`): no ROS, no
physics.

`FakeHapticWorld` is a table (top at z = 0) with the placed object as its catalog box and a
floating four-finger hand: a close within `grasp_radius_m` of the object's centre grips it
with all four fingertips (thumb opposite the others, forces weaker off centre, so the metric
has a peak), a lift carries a gripped object, whose weight the fingertips then feel. What a
lift does can be scripted (`lift_script`: "stable", "partial", "drop" (held at the hold's
start, gone at its end), "miss"). It is also the cell's `World` (`refuse`: services answering
success false, a missing object's remove is refused as the simulator does). `FakeDepthCameras`
renders the table and the object's box as points, so the real detection runs on them;
`FakeTactileHand` commands the hand (`failures`: codes the next commands end with, where
`fail_when` says); `FakeExplorer` runs the real explorers in a memory run store and computes
Q_v with the real wrench-space volume. The clock, the campaign log and the regrasp cell's
fakes are `regrasp_cell.testing.fake_ports`.
"""

from __future__ import annotations

import asyncio
import json
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from haptic_explore.explorer import RunStore
from haptic_explore.records import GraspMetric, HapticLiftRecord, HapticProbeRecord, HapticRunRecord
from haptic_explore.trials import ExplorationRun, Recommendation, Suggestion
from haptic_explore.wrench_space import active_contacts, force_wrench_space_volume
from regrasp_cell.campaign import (
    PointCapture,
    QuatPose,
    StepFailed,
    TactileHandAction,
    TactileHandCode,
    TactileHandRequest,
    TactileHandResult,
    TactileReading,
)
from regrasp_cell.sim import objects as catalog
from regrasp_cell.testing.fake_ports import FakeClock

HAND_S = 0.5  # simulated seconds a fake hand command takes
FINGERS = ("thumb", "index", "middle", "ring")
LIFT_SCRIPT = ("stable", "partial", "drop", "miss")
GRIP_N = 5.0  # squeeze of a centred grip, per fingertip
WEIGHT_N = 2.0  # what a lifted object weighs on the fingertips
TOP_DOWN_XYZW = np.array([1.0, 0.0, 0.0, 0.0])
MIN_FORCE_N = 0.05  # the metric's contact threshold
MIN_CONTACTS = 3
FINGERTIP_DEPTH_M = 0.15  # closed fingertips below the palm


@dataclass
class FakeHapticWorld:
    """The table, the placed object (a box of its catalog extents) and the hand."""

    grasp_radius_m: float = 0.05
    seed: int = 0

    def __post_init__(self) -> None:
        self.objects: dict[str, tuple[str, QuatPose]] = {}
        self.palm = np.array([0.30, 0.45, 0.35])
        self.closed = False
        self.grip: tuple[bool, ...] = (False,) * len(FINGERS)
        self.quality = 0.0  # 1 at the object's centre, 0 at grasp_radius_m
        self.held: str | None = None  # the object the fingers carry in the air
        self.reads_since_lift = 0
        self.lift_script: deque[str] = deque()
        self._lift_kind = "stable"
        self.refuse: dict[str, str] = {}  # "spawn", "remove", "randomize" -> message
        self.randomized_seeds: list[int] = []
        self.placements: list[QuatPose] = []

    # ------------------------------------------------------------------ World
    def _refused(self, service: str, what: str) -> None:
        if service in self.refuse:
            raise StepFailed(f"{what}: {self.refuse[service]}")

    async def spawn_at(self, kind: str, name: str, pose: QuatPose, what: str) -> str:
        self._refused("spawn", what)
        if name in self.objects:
            raise StepFailed(f"{what}: name {name!r} exists already")
        catalog.object_spec(kind)
        self.objects[name] = (kind, pose)
        self.placements.append(pose)
        return name

    async def spawn(self, kind: str, T_world_object: np.ndarray, what: str) -> str:
        position = np.array(T_world_object[:3, 3])
        xyzw = Rotation.from_matrix(T_world_object[:3, :3]).as_quat()
        return await self.spawn_at(kind, f"{kind}_{len(self.placements)}",
                                   QuatPose(position, xyzw), what)

    async def remove(self, name: str, what: str) -> None:
        self._refused("remove", what)
        if name not in self.objects:
            raise StepFailed(f"{what}: no object named {name!r} in the world")
        if name == self.held:
            self.held = None
        del self.objects[name]

    async def randomize(self, seed: int, what: str) -> str:
        self._refused("randomize", what)
        self.randomized_seeds.append(seed)
        return self.hidden_params()

    async def true_pose(self, name: str) -> QuatPose | None:
        return self.objects[name][1] if name in self.objects else None

    async def true_poses(self) -> dict[str, np.ndarray] | None:
        out = {}
        for name, (_, pose) in self.objects.items():
            T = np.eye(4)
            T[:3, :3] = Rotation.from_quat(pose.orientation_xyzw).as_matrix()
            T[:3, 3] = pose.position_m
            out[name] = T
        return out

    async def object_names(self, what: str) -> list[str]:
        return sorted(self.objects)

    def hidden_params(self) -> str:
        return json.dumps({"fake": True, "seed": self.seed})

    # ------------------------------------------------------------------ the object
    def box(self, name: str) -> tuple[np.ndarray, float, np.ndarray]:
        """(centre xy, yaw, extents) of an object's box on the table."""
        kind, pose = self.objects[name]
        yaw = float(Rotation.from_quat(pose.orientation_xyzw).as_euler("xyz")[2])
        return np.array(pose.position_m[:2]), yaw, np.array(catalog.object_spec(kind).dimensions_m)

    def _move_object(self, name: str, dz_m: float) -> None:
        kind, pose = self.objects[name]
        self.objects[name] = (kind, QuatPose(pose.position_m + np.array([0.0, 0.0, dz_m]),
                                             pose.orientation_xyzw))

    def _nearest(self) -> tuple[str | None, float]:
        best, dist = None, math.inf
        for name in self.objects:
            d = float(np.linalg.norm(self.box(name)[0] - self.palm[:2]))
            if d < dist:
                best, dist = name, d
        return best, dist

    # ------------------------------------------------------------------ the hand
    def close(self) -> None:
        self.closed = True
        name, dist = self._nearest()
        if name is None or dist > self.grasp_radius_m:
            self.grip, self.quality = (False,) * len(FINGERS), 0.0
            return
        self.quality = 1.0 - dist / self.grasp_radius_m
        self.grip = (True,) * len(FINGERS)

    def open(self) -> None:
        self.closed, self.held = False, None
        self.grip, self.quality = (False,) * len(FINGERS), 0.0

    def lift(self, height_m: float) -> None:
        if height_m > 0:
            kind = self.lift_script.popleft() if self.lift_script else "stable"
            if kind not in LIFT_SCRIPT:
                raise ValueError(f"lift_script: expected one of {LIFT_SCRIPT}, got {kind!r}")
            self._lift_kind = kind
            name, _ = self._nearest()
            if any(self.grip) and kind != "miss" and name is not None:
                self.held = name
                if kind == "partial":
                    self.grip = (True, True, False, False)
            else:
                self.grip = (False,) * len(FINGERS)
            self.reads_since_lift = 0
        if self.held is not None:
            self._move_object(self.held, height_m)
        self.palm = self.palm + np.array([0.0, 0.0, height_m])

    def reading(self, stamp_ns: int) -> TactileReading:
        """The fingertips now; a "drop" lift loses the object at the second read."""
        if self.held is not None:
            self.reads_since_lift += 1
            if self._lift_kind == "drop" and self.reads_since_lift >= 2:
                self._move_object(self.held, -(self.objects[self.held][1].position_m[2]
                                               - self._rest_z(self.held)))
                self.held, self.grip = None, (False,) * len(FINGERS)
        return self.snapshot(stamp_ns)

    def snapshot(self, stamp_ns: int) -> TactileReading:
        """The fingertips now, without counting as a read (a command's result state)."""
        grip = np.array(self.grip, dtype=bool)
        forces = np.zeros((len(FINGERS), 3))
        squeeze = GRIP_N * max(self.quality, 0.1)
        directions = np.array([[1.0, 0.0, -0.1], [-1.0, 0.3, -0.2], [-1.0, -0.3, -0.3],
                               [-1.0, 0.0, -0.4]])
        forces[grip] = squeeze * directions[grip]
        if self.held is not None and grip.any():
            forces[grip, 2] -= WEIGHT_N / grip.sum()
        points = np.tile(self.palm - np.array([0.0, 0.0, FINGERTIP_DEPTH_M]), (int(grip.sum()), 1))
        normals = -directions[grip] / np.linalg.norm(directions[grip], axis=1, keepdims=True)
        return TactileReading(
            stamp_ns=stamp_ns, frame_id="world", fingers=FINGERS, forces_n=forces,
            in_contact=grip, contact_finger=np.flatnonzero(grip), contact_points_m=points,
            contact_normals=normals.reshape(-1, 3),
            hand_pose=QuatPose(np.array(self.palm), TOP_DOWN_XYZW),
            state="grasping" if self.closed else "open")

    def _rest_z(self, name: str) -> float:
        return float(catalog.object_spec(self.objects[name][0]).rest_height_m)


class FakeTactileHand:
    """Commands the fake world's hand (HAND_S of simulated time each)."""

    def __init__(self, world: FakeHapticWorld, clock: FakeClock) -> None:
        self.world = world
        self.clock = clock
        self.failures: deque[TactileHandCode] = deque()  # the next commands end with these
        self.fail_when: Callable[[TactileHandRequest], bool] = lambda request: True
        self.open_timeouts = 0  # the next opens answer TIMEOUT (a finger wedged)
        self.ignored = 0  # the next this many commands answer SUCCEEDED and do nothing
        self.ignore_when: Callable[[TactileHandRequest], bool] = (
            lambda request: True)  # which commands `ignored` counts
        self.requests: list[TactileHandRequest] = []

    async def command(self, request: TactileHandRequest, what: str) -> TactileHandResult:
        self.requests.append(request)
        self.clock.advance(HAND_S)
        await asyncio.sleep(0)
        if self.failures and self.fail_when(request):
            return TactileHandResult(self.failures.popleft(), "scripted")
        world = self.world
        if self.ignored > 0 and self.ignore_when(request):
            self.ignored -= 1
            return self._done(TactileHandCode.SUCCEEDED, "")
        if request.action is TactileHandAction.MOVE and request.target is not None:
            world.palm = np.array(request.target.position_m, dtype=float)
        elif request.action is TactileHandAction.OPEN:
            world.open()
            if self.open_timeouts > 0:
                self.open_timeouts -= 1
                return self._done(TactileHandCode.TIMEOUT, "a finger did not open")
        elif request.action is TactileHandAction.CLOSE:
            world.close()
        elif request.action is TactileHandAction.LIFT:
            world.lift(request.lift_height_m)
        return self._done(TactileHandCode.SUCCEEDED, "")

    def _done(self, code: TactileHandCode, message: str) -> TactileHandResult:
        """The result with the hand's state as the command ended (as the driver sends it)."""
        return TactileHandResult(code, message, self.world.snapshot(self.clock.now_ns()))

    async def fresh_state(self) -> TactileReading:
        await asyncio.sleep(0)
        return self.world.reading(self.clock.now_ns())


class FakeDepthCameras:
    """The table and every object's box as points (float32, as over ROS), seeded noise."""

    def __init__(self, world: FakeHapticWorld, *, step_m: float = 0.005,
                 table_step_m: float = 0.01, noise_m: float = 0.0003) -> None:
        self.world = world
        self.step_m = step_m
        self.table_step_m = table_step_m
        self.noise_m = noise_m
        self.failures = 0  # the next this many captures fail
        self.hide_objects = False  # the cameras see the bare table
        self.rng = np.random.default_rng(world.seed)

    def _box_points(self, name: str) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        centre, yaw, (sx, sy, sz) = self.world.box(name)
        s = self.step_m
        xs, ys = np.arange(-sx / 2, sx / 2 + 1e-9, s), np.arange(-sy / 2, sy / 2 + 1e-9, s)
        zs = np.arange(0.0, sz + 1e-9, s)
        pts = [[x, y, sz] for x in xs for y in ys]
        pts += [[x, side * sy / 2, z] for x in xs for z in zs for side in (-1, 1)]
        pts += [[side * sx / 2, y, z] for y in ys for z in zs for side in (-1, 1)]
        R = Rotation.from_euler("z", yaw).as_matrix()
        return np.array(pts) @ R.T + [centre[0], centre[1], 0.0], centre, yaw, np.array([sx, sy])

    async def capture_points(self, what: str) -> PointCapture:
        await asyncio.sleep(0)
        if self.failures > 0:
            self.failures -= 1
            return PointCapture(False, "scripted: no views", np.zeros((0, 3), dtype=np.float32))
        g = np.arange(0.25, 0.65, self.table_step_m)
        h = np.arange(-0.25, 0.25, self.table_step_m)
        table = np.array([[x, y, 0.0] for x in g for y in h])
        parts = []
        for name in ([] if self.hide_objects else self.world.objects):
            points, centre, yaw, size = self._box_points(name)
            local = (table[:, :2] - centre) @ Rotation.from_euler("z", yaw).as_matrix()[:2, :2]
            table = table[~np.all(np.abs(local) < size / 2, axis=1)]  # hidden under the box
            parts.append(points)
        cloud = np.vstack([table, *parts])
        cloud = cloud + self.noise_m * self.rng.normal(size=cloud.shape)
        return PointCapture(True, f"{len(cloud)} fused points", cloud.astype(np.float32))


class FakeExplorer:
    """The explorer's services over a memory RunStore and the real Q_v (eq. 2)."""

    def __init__(self) -> None:
        self.store = RunStore(None)
        self.created: list[ExplorationRun] = []
        self.refuse: dict[str, str] = {}  # "create_run", "ask", ... -> message
        self.metrics: list[GraspMetric] = []

    def _refused(self, service: str, what: str) -> None:
        if service in self.refuse:
            raise StepFailed(f"{what}: {self.refuse[service]}")

    async def run_ids(self, what: str) -> list[str]:
        self._refused("list_runs", what)
        return self.store.run_ids()

    async def create_run(self, run: ExplorationRun, what: str) -> None:
        self._refused("create_run", what)
        params: dict[str, object] = {"bounds": run.bounds.tolist(), "n_probes": run.n_probes,
                                     "seed": run.seed}
        if run.method == "ubo":
            params["input_noise_cov"] = run.input_noise_cov.tolist()
        try:
            self.store.create(run.method, run_id=run.run_id, **params)
        except ValueError as error:
            raise StepFailed(f"{what}: {error}") from error
        self.created.append(run)

    async def ask(self, run_id: str, what: str) -> Suggestion:
        self._refused("ask", what)
        explorer = self.store.get(run_id)
        if explorer.done:
            return Suggestion(True, np.zeros(0), explorer.n_observed)
        return Suggestion(False, self.store.ask(run_id), explorer.n_observed)

    async def tell(self, run_id: str, x: np.ndarray, metric: float, what: str
                   ) -> Recommendation:
        self._refused("tell", what)
        self.store.tell(run_id, x, metric)
        best = self.store.best(run_id)
        return Recommendation(best.x, best.score, math.nan, best.criterion)

    async def best(self, run_id: str, what: str) -> Recommendation:
        self._refused("best", what)
        best = self.store.best(run_id)
        return Recommendation(best.x, best.score, best.observed, best.criterion)

    async def metric(self, reading: TactileReading, what: str) -> GraspMetric:
        self._refused("metric", what)
        n = int(active_contacts(reading.forces_n, min_force_n=MIN_FORCE_N).sum())
        if n < MIN_CONTACTS:
            metric = GraspMetric(0.0, n, 0.0, 0.0, False, f"fewer than {MIN_CONTACTS} contacts")
        else:
            q_v = force_wrench_space_volume(reading.forces_n, min_force_n=MIN_FORCE_N)
            metric = GraspMetric(q_v, n, 0.0, 0.0, False, "no GWS in the fake")
        self.metrics.append(metric)
        return metric


@dataclass
class FakeHapticRecords:
    """Keeps the published probe, lift and run records."""

    probes: list[HapticProbeRecord] = field(default_factory=list)
    lifts: list[HapticLiftRecord] = field(default_factory=list)
    runs: list[HapticRunRecord] = field(default_factory=list)

    def probe(self, record: HapticProbeRecord) -> None:
        self.probes.append(record)

    def lift(self, record: HapticLiftRecord) -> None:
        self.lifts.append(record)

    def run(self, record: HapticRunRecord) -> None:
        self.runs.append(record)

"""The scene of the simulated cell: table, edged platform, cube queue and catalog objects.

The world tracks its objects by name, draws the hidden "real world" parameters of a trial
(:mod:`regrasp_cell.sim.randomization`) and holds the armed faults. It steps nothing itself: it
lives in a :class:`~regrasp_cell.sim.physics.Physics`, and the arm, gripper, cameras and tactile
hand beside it are built by :func:`regrasp_cell.sim.cell.build_cell`; none of them is imported
here.

Faults come two ways: armed one-shot (:meth:`SimWorld.inject_camera_drop` and friends) and drawn
at the rates of a :class:`FaultConfig` from a stream seeded by the world's seed (reseeded by
every reset and rerandomize, i.e. by each trial's seed), so a campaign is a function of its
seed and configuration. Every fault that takes effect is reported to `fault_listener` as a
:class:`FaultEvent`. Zero rates draw nothing.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pybullet as p

from regrasp_cell.sim.errors import UnknownObjectError
from regrasp_cell.sim.physics import Physics
from regrasp_cell.sim.randomization import (
    HiddenParams,
    nominal_hidden_params,
    sample_hidden_params,
)
from regrasp_cell.sim.reality_gap import RealityGap
from regrasp_cell.sim.scene import SceneConfig

WOOD_RGBA = (0.80, 0.62, 0.40, 1.0)
ROBOT_NAME = "robot"


@dataclass
class ObjectRecord:
    """One body the world tracks by name (the robot is not one of them)."""

    name: str
    kind: str
    body_id: int
    static: bool


FAULT_STREAM = 0xFA17
"""Second word of the fault stream's seed, so it never equals another stream of the same seed."""


class FaultKind(enum.StrEnum):
    """What a fault did (the `kind` of a FaultEvent; `sim_world/<kind>` on /sim/faults)."""

    CAMERA_DROP = "camera_drop"
    GRIPPER_IGNORE = "gripper_ignore"
    NUDGE = "nudge"
    SLOW_DRIVER = "slow_driver"
    DROPPED_MESSAGE = "dropped_message"


@dataclass(frozen=True)
class FaultConfig:
    """Rates of drawn faults (probabilities in [0, 1], each per the event it can spoil) and
    their sizes. All rates 0 (the default) draws nothing: the world behaves as without faults."""

    camera_drop_per_frame: float = 0.0
    gripper_ignore_per_command: float = 0.0
    nudge_per_trial: float = 0.0
    slow_driver_per_command: float = 0.0
    dropped_message_per_message: float = 0.0
    nudge_distance_m: float = 0.01
    nudge_window_s: float = 20.0
    slow_driver_delay_s: float = 1.0
    gripper_dead_from_command: int = -1
    """A scripted fault: the gripper ignores its commands from this one on (0-based count of
    the world's gripper commands), as a hand that dies mid-campaign; -1 = never."""

    RATES = ("camera_drop_per_frame", "gripper_ignore_per_command", "nudge_per_trial",
             "slow_driver_per_command", "dropped_message_per_message")

    def __post_init__(self) -> None:
        for name in self.RATES:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0.0 <= value <= 1.0):
                raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
        for name in ("nudge_distance_m", "nudge_window_s", "slow_driver_delay_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        dead = self.gripper_dead_from_command
        if not (isinstance(dead, int) and not isinstance(dead, bool) and dead >= -1):
            raise ValueError(f"gripper_dead_from_command must be an int >= -1, got {dead!r}")

    def rates(self) -> dict[str, float]:
        return {name: float(getattr(self, name)) for name in self.RATES}


@dataclass(frozen=True)
class FaultEvent:
    """One fault that took effect: `count` is the how-manieth of its kind in this world,
    `time_ns` the physics time, `drawn` False for an armed (requested) one."""

    kind: FaultKind
    target: str
    detail: str
    time_ns: int
    count: int
    drawn: bool


FaultListener = Callable[[FaultEvent], None]


@dataclass
class FaultState:
    """One-shot faults armed by :meth:`SimWorld.inject_camera_drop` and friends, and the trial's
    drawn nudge (physics time ns it is due, None: none)."""

    camera_drop_all: bool = False
    camera_drop: set[str] = dataclasses.field(default_factory=set)
    gripper_ignore: int = 0
    nudge_due_ns: int | None = None


def _vec(name: str, value: Iterable[float], n: int) -> np.ndarray:
    a = np.asarray(value, dtype=float).reshape(-1)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be {n} finite numbers, got {value!r}")
    return a


def _quat(name: str, value: Iterable[float]) -> np.ndarray:
    q = _vec(name, value, 4)
    norm = float(np.linalg.norm(q))
    if norm < 1e-6:
        raise ValueError(f"{name} must be a non-zero quaternion (x, y, z, w), got {value!r}")
    return q / norm


def build_box(
    client_id: int,
    half_extents: Iterable[float],
    position: Iterable[float],
    orientation_xyzw: Iterable[float] = (0.0, 0.0, 0.0, 1.0),
    *,
    mass_kg: float = 0.0,
    lateral_friction: float = 0.6,
    spinning_friction: float = 0.0,
    rgba: Iterable[float] = (0.6, 0.6, 0.6, 1.0),
    com_offset_m: Iterable[float] | None = None,
) -> int:
    """A single-link box body (static when ``mass_kg`` is 0); ``com_offset_m`` moves its centre
    of mass from the box's centre (box frame; the body's frame stays the box's centre)."""
    he = [float(v) for v in half_extents]
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=he, physicsClientId=client_id)
    vis = p.createVisualShape(
        p.GEOM_BOX, halfExtents=he, rgbaColor=list(rgba), physicsClientId=client_id
    )
    inertial = ({} if com_offset_m is None
                else {"baseInertialFramePosition": [float(v) for v in com_offset_m]})
    body = p.createMultiBody(
        baseMass=float(mass_kg),
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=[float(v) for v in position],
        baseOrientation=[float(v) for v in orientation_xyzw],
        physicsClientId=client_id,
        **inertial,
    )
    p.changeDynamics(
        body,
        -1,
        lateralFriction=float(lateral_friction),
        spinningFriction=float(spinning_friction),
        rollingFriction=0.0,
        restitution=0.0,
        physicsClientId=client_id,
    )
    return body


class SimWorld:
    """A simulated grasp cell's scene: table, edged platform, cube queue, catalog objects.

    ``seed`` draws the hidden "real world" parameters (:mod:`regrasp_cell.sim.randomization`);
    ``nominal=True`` builds the same scene with the config's nominal values (simulator
    baseline); ``hidden`` rebuilds a recorded world exactly. ``reality_gap`` (None: none)
    puts the platform at its true pose, off the scene config's calibrated one by the campaign's
    drawn error, and gives each cube its drawn offset centre of mass
    (:mod:`regrasp_cell.sim.reality_gap`); it stays through resets and re-randomizations.

    ``sleep_threshold`` > 0 lets free objects that have rested for 2 s sleep (Bullet stops
    integrating them until a contact with a moving body wakes them): each physics step of a
    scene with resting cubes costs less. The threshold is Bullet's multibody motion measure,
    the sum of squared base velocities (m/s, rad/s); 1e-6 is about 1 mm/s. A teleport does not
    wake a body in Bullet, so every method here that moves, adds, removes or changes objects
    wakes them all (:meth:`wake`).

    ``robot_body_id`` is the arm's body, set by the cell after the arm is loaded: not a tracked
    object, but named "robot" and rendered by the cameras. ``bodies_version`` counts changes
    of the set of bodies (spawn, remove, rebuild), so caches keyed by body id know when to go.
    """

    def __init__(
        self,
        physics: Physics,
        config: SceneConfig | None = None,
        *,
        seed: int | None = 0,
        nominal: bool = False,
        hidden: HiddenParams | None = None,
        sleep_threshold: float = 0.0,
        reality_gap: RealityGap | None = None,
    ) -> None:
        self.reality_gap = reality_gap
        if not (isinstance(sleep_threshold, int | float) and math.isfinite(sleep_threshold)
                and sleep_threshold >= 0):
            raise ValueError(f"sleep_threshold must be >= 0, got {sleep_threshold!r}")
        self.sleep_threshold = float(sleep_threshold)
        self.config = config if config is not None else SceneConfig()
        self.config.validate()
        self.physics = physics
        self._nominal = bool(nominal)
        self._seed = seed
        self._fixed_hidden = hidden
        self.robot_body_id: int | None = None
        self.bodies_version = 0
        self.fault_config = FaultConfig()
        self.fault_listener: FaultListener | None = None
        self.fault_counts: dict[FaultKind, int] = {kind: 0 for kind in FaultKind}
        self.gripper_commands = 0
        """Gripper commands given since the world was made (resets and re-randomizations keep
        counting: `FaultConfig.gripper_dead_from_command` counts them)."""
        self._build()

    # ----------------------------------------------------------------- lifecycle
    @property
    def nominal(self) -> bool:
        """True when the hidden parameters are the config's nominal values."""
        return self._nominal

    def _draw_hidden(self) -> HiddenParams:
        if self._fixed_hidden is not None:
            return self._fixed_hidden
        if self._nominal or self._seed is None:
            return nominal_hidden_params(self.config, noise_seed=self._seed or 0)
        return sample_hidden_params(self.config, int(self._seed))

    def _build(self) -> None:
        cid = self.physics.client_id
        cfg = self.config
        self.hidden: HiddenParams = self._draw_hidden()
        self.physics.reseed(self.hidden.noise_seed)
        self.physics.restart()
        self.robot_body_id = None
        self.bodies_version += 1
        self._objects: dict[str, ObjectRecord] = {}
        self.faults = FaultState()
        self._reseed_faults(self._seed or 0)
        t = cfg.table
        hx, hy, hz = (0.5 * s for s in t.size)
        body = build_box(
            cid,
            (hx, hy, hz),
            (t.center_xy[0], t.center_xy[1], -hz),
            lateral_friction=self.hidden.table_lateral_friction,
            rgba=(0.55, 0.45, 0.35, 1.0),
        )
        self._objects["table"] = ObjectRecord("table", "table", body, True)
        if t.foam_depth_m > 0.0:
            body = build_box(
                cid,
                (hx, hy, hz),
                (t.center_xy[0], t.center_xy[1], -t.foam_depth_m - hz),
                lateral_friction=self.hidden.table_lateral_friction,
                rgba=(0.3, 0.3, 0.3, 1.0),
            )
            self._objects["foam_base"] = ObjectRecord("foam_base", "foam_base", body, True)
        if cfg.platform is not None:
            pl = cfg.platform
            he = tuple(0.5 * s for s in pl.size)
            position = (pl.center_xy[0], pl.center_xy[1], he[2])
            orientation = (0.0, 0.0, 0.0, 1.0)
            if self.reality_gap is not None:
                dx, dy, dz, dyaw = self.reality_gap.platform_offset
                position = (position[0] + dx, position[1] + dy, position[2] + dz)
                orientation = (0.0, 0.0, math.sin(dyaw / 2), math.cos(dyaw / 2))
            body = build_box(
                cid,
                he,
                position,
                orientation,
                lateral_friction=self.hidden.platform_lateral_friction,
                rgba=(0.7, 0.72, 0.75, 1.0),
            )
            self._objects["platform"] = ObjectRecord("platform", "platform", body, True)
        s = self.hidden.object_size_m
        yaw = cfg.cubes.yaw_rad
        q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
        for k, (x, y) in enumerate(cfg.cubes.positions()):
            self.spawn("cube", (x, y, 0.5 * s), q, name=f"cube_{k}")

    def reset(self, seed: int | None = None, *, nominal: bool | None = None) -> HiddenParams:
        """Rebuild the scene at t = 0 (the physics restarts empty); a new ``seed`` draws new
        hidden parameters, ``nominal`` switches between nominal and randomized ones."""
        if seed is not None:
            if not isinstance(seed, int | np.integer) or isinstance(seed, bool) or seed < 0:
                raise ValueError(f"seed must be a non-negative int, got {seed!r}")
            self._seed = int(seed)
            self._fixed_hidden = None
        if nominal is not None:
            self._nominal = bool(nominal)
        self._build()
        return self.hidden

    def rerandomize(self, seed: int) -> HiddenParams:
        """Draw the next trial's hidden parameters and apply them in place, moving nothing.

        Friction, mass, gripper force and actuation noise change at once (the cameras reseed
        their noise through the cell); every cube keeps its size (a property of that physical
        cube), and ``object_size_m`` applies to cubes spawned from now on. A nominal world
        stays nominal.
        """
        if not isinstance(seed, int | np.integer) or isinstance(seed, bool) or seed < 0:
            raise ValueError(f"seed must be a non-negative int, got {seed!r}")
        old = self.hidden
        if self._nominal:
            new = nominal_hidden_params(self.config, noise_seed=int(seed))
        else:
            new = sample_hidden_params(self.config, int(seed))
        cid = self.client_id
        for record in self._objects.values():
            if record.kind == "table":
                p.changeDynamics(
                    record.body_id, -1, lateralFriction=new.table_lateral_friction,
                    physicsClientId=cid,
                )
            elif record.kind == "platform":
                p.changeDynamics(
                    record.body_id, -1, lateralFriction=new.platform_lateral_friction,
                    physicsClientId=cid,
                )
            elif record.kind == "cube":
                info = p.getDynamicsInfo(record.body_id, -1, physicsClientId=cid)
                ratio = new.object_mass_kg / info[0]
                p.changeDynamics(
                    record.body_id, -1,
                    mass=new.object_mass_kg,
                    localInertiaDiagonal=[v * ratio for v in info[2]],
                    lateralFriction=new.object_lateral_friction,
                    spinningFriction=new.object_spinning_friction,
                    physicsClientId=cid,
                )
            elif not record.static:
                mass_ratio = new.object_mass_scale / old.object_mass_scale
                friction_ratio = new.object_friction_scale / old.object_friction_scale
                for link in range(-1, p.getNumJoints(record.body_id, physicsClientId=cid)):
                    info = p.getDynamicsInfo(record.body_id, link, physicsClientId=cid)
                    p.changeDynamics(
                        record.body_id, link,
                        mass=info[0] * mass_ratio,
                        localInertiaDiagonal=[v * mass_ratio for v in info[2]],
                        lateralFriction=info[1] * friction_ratio,
                        physicsClientId=cid,
                    )
        self.hidden = new
        self._seed = int(seed)
        self.physics.reseed(new.noise_seed)
        self.wake()
        self._reseed_faults(int(seed))
        return new

    @property
    def client_id(self) -> int:
        """The pybullet client of this world's physics."""
        return self.physics.client_id

    # ----------------------------------------------------------------- objects
    @property
    def object_names(self) -> list[str]:
        return list(self._objects)

    def body_id(self, name: str) -> int:
        try:
            return self._objects[name].body_id
        except KeyError:
            raise UnknownObjectError(f"no object named {name!r} in the world") from None

    def object_record(self, name: str) -> ObjectRecord:
        try:
            return self._objects[name]
        except KeyError:
            raise UnknownObjectError(f"no object named {name!r} in the world") from None

    def name_of_body(self, body_id: int) -> str | None:
        if self.robot_body_id is not None and body_id == self.robot_body_id:
            return ROBOT_NAME
        for rec in self._objects.values():
            if rec.body_id == body_id:
                return rec.name
        return None

    def static_body_ids(self) -> list[int]:
        return [r.body_id for r in self._objects.values() if r.static]

    def body_ids(self) -> list[int]:
        """Every body in the scene: the tracked objects in their order, then the robot's."""
        bodies = [rec.body_id for rec in self._objects.values()]
        if self.robot_body_id is not None:
            bodies.append(self.robot_body_id)
        return bodies

    def spawn(
        self,
        kind: str,
        position: Iterable[float],
        orientation_xyzw: Iterable[float] = (0.0, 0.0, 0.0, 1.0),
        *,
        name: str | None = None,
        **overrides: Any,
    ) -> str:
        """Add an object of catalog ``kind`` and return its instance name.

        ``"cube"`` is the 50 mm wooden cube with this trial's hidden size, mass and friction
        (``size_m``, ``mass_kg``, ``lateral_friction`` override them); every other kind is built
        by ``regrasp_cell.sim.objects.build_object``.
        """
        pos = _vec("position", position, 3)
        q = _quat("orientation_xyzw", orientation_xyzw)
        if not isinstance(kind, str) or not kind:
            raise ValueError(f"kind must be a non-empty string, got {kind!r}")
        if name is None:
            k = 0
            while f"{kind}_{k}" in self._objects:
                k += 1
            name = f"{kind}_{k}"
        elif name in self._objects:
            raise ValueError(f"name {name!r} is already used in the world")
        if kind == "cube":
            h = self.hidden
            size = float(overrides.pop("size_m", h.object_size_m))
            mass = float(overrides.pop("mass_kg", h.object_mass_kg))
            mu = float(overrides.pop("lateral_friction", h.object_lateral_friction))
            if overrides:
                raise ValueError(f"unknown cube overrides {sorted(overrides)!r}")
            if not (size > 0 and mass > 0 and mu >= 0):
                raise ValueError(
                    f"cube needs size_m > 0, mass_kg > 0, lateral_friction >= 0; "
                    f"got {size}, {mass}, {mu}"
                )
            body = build_box(
                self.client_id,
                (0.5 * size,) * 3,
                pos,
                q,
                mass_kg=mass,
                lateral_friction=mu,
                spinning_friction=h.object_spinning_friction,
                rgba=WOOD_RGBA,
                com_offset_m=(None if self.reality_gap is None
                              else self.reality_gap.cube_com_offset(name)),
            )
            static = False
        else:
            try:
                from regrasp_cell.sim.objects import build_object
            except ImportError as exc:
                raise UnknownObjectError(
                    f"object kind {kind!r} needs regrasp_cell.sim.objects, which is missing"
                ) from exc
            h = self.hidden
            kw = dict(overrides)
            kw.setdefault("scale", h.object_size_scale)
            try:
                body = int(build_object(self.client_id, kind, tuple(pos), tuple(q), **kw))
            except KeyError as exc:
                raise UnknownObjectError(f"unknown object kind {kind!r}: {exc}") from exc
            self._randomize_body(body, "mass_kg" not in overrides,
                                 "lateral_friction" not in overrides)
            static = p.getDynamicsInfo(body, -1, physicsClientId=self.client_id)[0] == 0.0
            static = static and p.getNumJoints(body, physicsClientId=self.client_id) == 0
        self._objects[name] = ObjectRecord(name, kind, body, static)
        if self.sleep_threshold > 0 and not static:
            p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING,
                             sleepThreshold=self.sleep_threshold, physicsClientId=self.client_id)
        self.bodies_version += 1
        self.wake()
        return name

    def _randomize_body(self, body: int, mass: bool, friction: bool) -> None:
        """Apply this trial's mass and friction scales to every link of a catalog body."""
        h, cid = self.hidden, self.client_id
        for link in range(-1, p.getNumJoints(body, physicsClientId=cid)):
            info = p.getDynamicsInfo(body, link, physicsClientId=cid)
            kw: dict[str, object] = {}
            if mass and info[0] > 0 and h.object_mass_scale != 1.0:
                # Scale the inertia with the mass: changeDynamics(mass=...) alone would recompute
                # a compound body's inertia from its bounding box.
                kw["mass"] = info[0] * h.object_mass_scale
                kw["localInertiaDiagonal"] = [v * h.object_mass_scale for v in info[2]]
            if friction and h.object_friction_scale != 1.0:
                kw["lateralFriction"] = info[1] * h.object_friction_scale
            if kw:
                p.changeDynamics(body, link, physicsClientId=cid, **kw)

    def remove(self, name: str) -> None:
        rec = self.object_record(name)
        p.removeBody(rec.body_id, physicsClientId=self.client_id)
        del self._objects[name]
        self.bodies_version += 1
        self.wake()  # what rested on it must fall

    def pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Ground-truth (position m, quaternion x y z w) of the object's base frame."""
        b = self.body_id(name)
        cid = self.client_id
        pos, q = p.getBasePositionAndOrientation(b, physicsClientId=cid)
        li_pos, li_q = p.getDynamicsInfo(b, -1, physicsClientId=cid)[3:5]
        inv_p, inv_q = p.invertTransform(li_pos, li_q)
        pos, q = p.multiplyTransforms(pos, q, inv_p, inv_q)
        return np.array(pos), np.array(q)

    def set_pose(
        self, name: str, position: Iterable[float], orientation_xyzw: Iterable[float]
    ) -> None:
        """Teleport an object (velocity zeroed); setup and fault injection only."""
        pos = _vec("position", position, 3)
        q = _quat("orientation_xyzw", orientation_xyzw)
        b = self.body_id(name)
        self._reset_frame_pose(b, pos, q)
        p.resetBaseVelocity(b, [0, 0, 0], [0, 0, 0], physicsClientId=self.client_id)

    def _reset_frame_pose(self, body: int, pos: np.ndarray, q: np.ndarray) -> None:
        """Place the body's model frame (not its centre of mass) at ``pos``, ``q``; a teleport
        wakes the sleeping objects (Bullet would not)."""
        li_pos, li_q = p.getDynamicsInfo(body, -1, physicsClientId=self.client_id)[3:5]
        cp, cq = p.multiplyTransforms(pos.tolist(), q.tolist(), li_pos, li_q)
        p.resetBasePositionAndOrientation(body, cp, cq, physicsClientId=self.client_id)
        self.wake()

    def wake(self) -> None:
        """Wake every sleeping free object (after a teleport, spawn, removal or a change of
        mass or friction: Bullet would leave a sleeping body where it was)."""
        if self.sleep_threshold <= 0:
            return
        for rec in self._objects.values():
            if not rec.static:
                p.changeDynamics(rec.body_id, -1, activationState=p.ACTIVATION_STATE_WAKE_UP,
                                 physicsClientId=self.client_id)

    def ground_truth_poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Poses of all tracked objects; for evaluation and recording, never for decisions."""
        return {name: self.pose(name) for name in self._objects}

    def platform_edge(self) -> tuple[np.ndarray, np.ndarray]:
        """End points (world, m) of the platform's straight top edge used for the regrasp."""
        pl = self.config.platform
        if pl is None:
            raise UnknownObjectError("this scene has no platform")
        cx, cy = pl.center_xy
        hx, hy, h = 0.5 * pl.size[0], 0.5 * pl.size[1], pl.size[2]
        sign = -1.0 if pl.edge_side[0] == "-" else 1.0
        if pl.edge_side[1] == "x":
            a = np.array([cx + sign * hx, cy - hy, h])
            b = np.array([cx + sign * hx, cy + hy, h])
        else:
            a = np.array([cx - hx, cy + sign * hy, h])
            b = np.array([cx + hx, cy + sign * hy, h])
        return a, b

    # ----------------------------------------------------------------- faults
    def inject_camera_drop(self, camera: str | None = None) -> None:
        """Drop the next frame of ``camera`` (or of every camera when None)."""
        if camera is None:
            self.faults.camera_drop_all = True
            return
        if camera not in {c.name for c in self.config.cameras}:
            raise UnknownObjectError(f"no camera named {camera!r}")
        self.faults.camera_drop.add(camera)

    def inject_gripper_ignore(self, count: int = 1) -> None:
        """The next ``count`` gripper commands are silently ignored by the hand."""
        if not isinstance(count, int) or count < 1:
            raise ValueError(f"count must be a positive int, got {count!r}")
        self.faults.gripper_ignore += count

    def nudge(
        self,
        name: str,
        displacement_m: Iterable[float],
        rotation_xyzw: Iterable[float] | None = None,
        *,
        report: bool = True,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Displace an object by ``displacement_m`` (world frame) and optionally rotate it;
        reported to the fault listener unless ``report`` is False."""
        d = _vec("displacement_m", displacement_m, 3)
        pos, q = self.pose(name)
        if rotation_xyzw is not None:
            r = _quat("rotation_xyzw", rotation_xyzw)
            _, q = p.multiplyTransforms([0, 0, 0], r.tolist(), [0, 0, 0], q.tolist())
        b = self.body_id(name)
        lin, ang = p.getBaseVelocity(b, physicsClientId=self.client_id)
        self._reset_frame_pose(b, pos + d, np.asarray(q, float))
        p.resetBaseVelocity(b, lin, ang, physicsClientId=self.client_id)
        if report:
            self._report(FaultKind.NUDGE, name, f"nudged by {d.tolist()} m", drawn=False)
        return self.pose(name)

    def configure_faults(self, config: FaultConfig) -> None:
        """Draw faults at `config`'s rates from now on (the stream restarts from the seed)."""
        self.fault_config = config
        self._reseed_faults(self._seed or 0)

    def take_camera_drops(self, cameras: list[str]) -> list[bool]:
        """Per camera of a capture, in order, whether its frame is dropped; the faults armed
        for them (one each) and a drop of every camera are spent, then each other frame is
        dropped at `camera_drop_per_frame`."""
        f = self.faults
        dropped = []
        for camera in cameras:
            armed = camera in f.camera_drop or f.camera_drop_all
            f.camera_drop.discard(camera)
            drop = armed or self._draw(self.fault_config.camera_drop_per_frame)
            if drop:
                self._report(FaultKind.CAMERA_DROP, camera, "frame dropped", drawn=not armed)
            dropped.append(drop)
        f.camera_drop_all = False
        return dropped

    def take_gripper_ignore(self) -> bool:
        """True when the gripper command being given now is to be ignored (the scripted dead
        gripper, else an armed one is spent, else drawn at `gripper_ignore_per_command`)."""
        index, self.gripper_commands = self.gripper_commands, self.gripper_commands + 1
        dead_from = self.fault_config.gripper_dead_from_command
        if 0 <= dead_from <= index:
            self._report(FaultKind.GRIPPER_IGNORE, "gripper",
                         f"command {index} ignored (dead from command {dead_from})", drawn=False)
            return True
        armed = self.faults.gripper_ignore > 0
        if armed:
            self.faults.gripper_ignore -= 1
        if armed or self._draw(self.fault_config.gripper_ignore_per_command):
            self._report(FaultKind.GRIPPER_IGNORE, "gripper", "command ignored", drawn=not armed)
            return True
        return False

    def take_slow_driver(self, driver: str) -> bool:
        """Whether the driver command starting now answers late (drawn at
        `slow_driver_per_command`; the caller holds the answer `slow_driver_delay_s`)."""
        if self._draw(self.fault_config.slow_driver_per_command):
            self._report(FaultKind.SLOW_DRIVER, driver,
                         f"answer held {self.fault_config.slow_driver_delay_s:g} wall s",
                         drawn=True)
            return True
        return False

    def take_message_drop(self, topic: str) -> bool:
        """Whether the state message about to be published on `topic` is dropped (drawn at
        `dropped_message_per_message`)."""
        if self._draw(self.fault_config.dropped_message_per_message):
            self._report(FaultKind.DROPPED_MESSAGE, topic, "message not published", drawn=True)
            return True
        return False

    def fire_due_nudge(self) -> FaultEvent | None:
        """Nudge the cube in play (the free object nearest the platform edge, else the first
        free one) by `nudge_distance_m` horizontally once the trial's drawn nudge is due."""
        due = self.faults.nudge_due_ns
        if due is None or self.physics.time_ns < due:
            return None
        self.faults.nudge_due_ns = None
        target = self._nudge_target()
        if target is None:
            return None
        heading = float(self._fault_rng.uniform(0.0, 2.0 * math.pi))
        d = self.fault_config.nudge_distance_m * np.array([math.cos(heading),
                                                           math.sin(heading), 0.0])
        self.nudge(target, d, report=False)
        return self._report(FaultKind.NUDGE, target,
                            f"nudged by {np.round(d, 4).tolist()} m", drawn=True)

    def _nudge_target(self) -> str | None:
        free = [rec.name for rec in self._objects.values() if not rec.static]
        if not free:
            return None
        if self.config.platform is None:
            return free[0]
        a, b = self.platform_edge()
        middle = 0.5 * (a + b)
        return min(free, key=lambda name: float(np.linalg.norm(self.pose(name)[0] - middle)))

    def _reseed_faults(self, seed: int) -> None:
        """Restart the fault stream from `seed` and draw this trial's nudge (if any)."""
        self._fault_rng = np.random.default_rng([int(seed), FAULT_STREAM])
        cfg = self.fault_config
        self.faults.nudge_due_ns = None
        if self._draw(cfg.nudge_per_trial):
            delay_s = float(self._fault_rng.uniform(0.0, cfg.nudge_window_s))
            self.faults.nudge_due_ns = self.physics.time_ns + round(delay_s * 1e9)

    def _draw(self, rate: float) -> bool:
        """One draw of the fault stream at `rate`; none at all at rate 0."""
        return rate > 0.0 and bool(self._fault_rng.random() < rate)

    def _report(self, kind: FaultKind, target: str, detail: str, *, drawn: bool) -> FaultEvent:
        self.fault_counts[kind] += 1
        event = FaultEvent(kind, target, detail, self.physics.time_ns, self.fault_counts[kind],
                           drawn)
        if self.fault_listener is not None:
            self.fault_listener(event)
        return event

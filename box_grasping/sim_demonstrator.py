"""Scripted demonstrator of paper 002, Sec. III, in simulation (the "skilled operator" in sim).

The paper's operator holds the robotic hand by a handle and grasps 56 boxes that are rigidly
fixed to a platform; a motion-capture system records the hand pose relative to the box.  Here a
floating Panda parallel-jaw hand (the hand link of franka_panda/panda.urdf with its two fingers,
driven by a fixed constraint instead of the arm: the arm would only add reachability limits a
handheld hand does not have, and cost time) plays the hand, and this module plays the operator:

1. for each protocol item (box, face, side; `demonstrations.protocol`) the operator aims at a
   grasp in the face frame F: TCP on the face normal through the face centre, `depth_fraction`
   of the box depth behind the face (capped at `depth_cap_mm`, at least `depth_min_mm`), hand
   axes = F; human imprecision is Gaussian noise on that pose, and the hand turned by 180 deg
   about the normal half the time (the operator does not care which way round);
2. the box is fixed in the world (the paper's platform), the hand approaches along the face
   normal from `approach_m` away with open jaws and closes with `grip_force_N`;
3. the TCP pose relative to the box is read as the tracker would (the achieved pose, after the
   fingers settled, not the aimed one);
4. the box is released and the hand lifts `lift_m` in `lift_s` (Sec. IV's success test); the
   demonstration counts as successful when the box rose with the hand (at least
   `success_lift_fraction` of the lift) and the jaws are still apart;
5. only successful demonstrations are kept (source "synthetic_sim"); an item whose grasp fails
   is retried with fresh noise up to `max_attempts` times, and every attempt is logged.

The simulator's ground truth decides the outcome: the demonstrator is the human who watches the
box, not a trial runner.  Boxes whose jaw span exceeds the hand's opening (80 mm for the Panda
hand, 140 mm for `hand="panda_wide"`) cannot be grasped and produce no demonstration (the
SoftHand's bound was 90 mm).
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data
from scipy.spatial.transform import Rotation

from box_grasping.candidates import face_frame, pose_from_vector, tree_input
from box_grasping.demonstrations import Demonstration, DemoSpec
from regrasp_cell import geometry
from regrasp_cell.sim.hands import hand_spec

__all__ = ["AttemptLog", "DemonstratorConfig", "Execution", "SimDemonstrator",
           "aimed_face_pose"]

TCP_OFFSET_M = 0.105  # panda_grasptarget below the hand link (franka_panda/panda.urdf)
FINGER_ORIGIN_M = 0.0584


@dataclass(frozen=True)
class DemonstratorConfig:
    """The scripted operator's policy and the physical test (lengths m unless named)."""

    depth_fraction: float = 0.5
    depth_cap_mm: float = 30.0
    depth_min_mm: float = 6.0
    noise_mm: float = 2.0
    noise_rad: float = 0.04
    approach_m: float = 0.08
    approach_speed_m_s: float = 0.1
    grip_force_N: float = 20.0
    close_s: float = 1.0
    lift_m: float = 0.15
    lift_s: float = 5.5
    success_lift_fraction: float = 0.8
    min_gap_m: float = 0.002
    open_margin_m: float = 0.0005
    approach_contact_N: float = 5.0
    box_density_kg_m3: float = 400.0
    box_friction: float = 0.6
    hand_max_force_N: float = 400.0
    max_attempts: int = 3
    time_step_hz: int = 240
    seed: int = 0
    hand: str = "panda"  # regrasp_cell.sim.hands.HandKind: the floating hand's stroke

    @property
    def finger_travel_m(self) -> float:
        """Travel of each finger of the configured hand (half its stroke)."""
        return hand_spec(self.hand).finger_travel_m

    def validate(self) -> None:
        hand_spec(self.hand)
        positive = ("depth_fraction", "depth_cap_mm", "approach_m", "approach_speed_m_s",
                    "grip_force_N", "close_s", "lift_m", "lift_s", "box_density_kg_m3",
                    "hand_max_force_N")
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"DemonstratorConfig.{name} must be > 0, got {v!r}")
        for name in ("depth_min_mm", "noise_mm", "noise_rad", "min_gap_m", "box_friction",
                     "open_margin_m", "approach_contact_N"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"DemonstratorConfig.{name} must be >= 0, got {v!r}")
        if not 0.0 < self.success_lift_fraction <= 1.0:
            raise ValueError("DemonstratorConfig.success_lift_fraction must be in (0, 1]")
        if self.max_attempts < 1 or self.time_step_hz < 60:
            raise ValueError("DemonstratorConfig.max_attempts must be >= 1 and "
                             "time_step_hz >= 60")


@dataclass(frozen=True)
class Execution:
    """What one executed grasp did: lifted or why not, the box's rise, the jaw gap after the
    lift, the largest approach contact, the box's slip in the hand during the lift and the
    tracked TCP pose in the box frame after closing."""

    ok: bool
    reason: str
    rise_m: float
    gap_m: float
    bump_N: float
    slip_mm: float
    T_box_hand: np.ndarray


@dataclass(frozen=True)
class AttemptLog:
    """One executed attempt (kept or not), for the report."""

    spec: DemoSpec
    attempt: int
    success: bool
    rise_m: float
    gap_m: float
    reason: str


def aimed_face_pose(x_mm: np.ndarray, cfg: DemonstratorConfig) -> np.ndarray:
    """The operator's intended 6-D grasp y in the face frame (mm, rad) for tree input x."""
    depth = min(cfg.depth_cap_mm, max(cfg.depth_min_mm, cfg.depth_fraction * float(x_mm[2])))
    return np.array([0.0, 0.0, depth, 0.0, 0.0, 0.0])


def _hand_urdf(finger_travel_m: float) -> str:
    """The Panda hand of panda.urdf as a free body (hand link as base, inertia at its origin),
    each finger travelling `finger_travel_m` (the stock 0.04 or the wide hand's)."""
    mesh = Path(pybullet_data.getDataPath()) / "franka_panda" / "meshes" / "collision"
    contact = ("<contact><friction_anchor/><stiffness value=\"30000.0\"/>"
               "<damping value=\"1000.0\"/><spinning_friction value=\"0.1\"/>"
               "<lateral_friction value=\"1.0\"/></contact>")

    def finger(name: str, yaw: float) -> str:
        return (f'<link name="{name}">{contact}<inertial><origin xyz="0 0 0.02"/>'
                '<mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" '
                'izz="1e-4"/></inertial><collision>'
                f'<origin rpy="0 0 {yaw}" xyz="0 0 0"/><geometry><mesh filename='
                f'"{mesh / "finger.obj"}"/></geometry></collision></link>')

    def joint(name: str, child: str, axis: str) -> str:
        return (f'<joint name="{name}" type="prismatic"><parent link="hand"/>'
                f'<child link="{child}"/><origin xyz="0 0 {FINGER_ORIGIN_M}"/>'
                f'<axis xyz="{axis}"/><limit effort="70" lower="0" upper="{finger_travel_m}" '
                'velocity="0.2"/></joint>')

    return (
        '<?xml version="1.0"?><robot name="floating_panda_hand">'
        '<link name="hand"><inertial><origin xyz="0 0 0"/><mass value="0.81"/>'
        '<inertia ixx="2e-3" ixy="0" ixz="0" iyy="2e-3" iyz="0" izz="2e-3"/></inertial>'
        f'<collision><geometry><mesh filename="{mesh / "hand.obj"}"/></geometry></collision>'
        '</link>'
        f'{finger("left", 0.0)}{finger("right", math.pi)}'
        f'{joint("finger1", "left", "0 1 0")}{joint("finger2", "right", "0 -1 0")}'
        '</robot>'
    )


class SimDemonstrator:
    """A pybullet DIRECT world with one floating Panda hand; `run` follows the protocol."""

    def __init__(self, config: DemonstratorConfig | None = None) -> None:
        self.config = config or DemonstratorConfig()
        self.config.validate()
        self.rng = np.random.default_rng(self.config.seed)
        self.cid = p.connect(p.DIRECT)
        p.setGravity(0, 0, -9.81, physicsClientId=self.cid)
        p.setPhysicsEngineParameter(fixedTimeStep=1.0 / self.config.time_step_hz,
                                    numSolverIterations=50, physicsClientId=self.cid)
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "hand.urdf"
            path.write_text(_hand_urdf(self.config.finger_travel_m))
            self.hand = p.loadURDF(str(path), [0, 0, 1.0], physicsClientId=self.cid)
        self.hold = p.createConstraint(self.hand, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0],
                                       [0, 0, 0], [0, 0, 1.0], physicsClientId=self.cid)
        p.changeConstraint(self.hold, maxForce=self.config.hand_max_force_N,
                           physicsClientId=self.cid)
        gear = p.createConstraint(self.hand, 0, self.hand, 1, p.JOINT_GEAR, [1, 0, 0],
                                  [0, 0, 0], [0, 0, 0], physicsClientId=self.cid)
        p.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=50, physicsClientId=self.cid)
        self.box: int | None = None
        self.steps = 0

    def close(self) -> None:
        if self.cid >= 0:
            p.disconnect(physicsClientId=self.cid)
            self.cid = -1

    def __enter__(self) -> SimDemonstrator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ primitives
    def _step(self, seconds: float) -> None:
        n = max(1, round(seconds * self.config.time_step_hz))
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.cid)
        self.steps += n

    def _fingers(self, width_m: float, force_N: float) -> None:
        for j in (0, 1):
            p.setJointMotorControl2(self.hand, j, p.POSITION_CONTROL, targetPosition=width_m / 2,
                                    force=force_N, maxVelocity=0.1, physicsClientId=self.cid)

    def _gap_m(self) -> float:
        return float(sum(s[0] for s in p.getJointStates(self.hand, [0, 1],
                                                         physicsClientId=self.cid)))

    @staticmethod
    def _hand_from_tcp(T_world_tcp: np.ndarray) -> tuple[list[float], list[float]]:
        T = T_world_tcp.copy()
        T[:3, 3] = T[:3, 3] - TCP_OFFSET_M * T[:3, 2]
        return T[:3, 3].tolist(), Rotation.from_matrix(T[:3, :3]).as_quat().tolist()

    def _teleport(self, T_world_tcp: np.ndarray, finger_m: float) -> None:
        pos, q = self._hand_from_tcp(T_world_tcp)
        p.resetBasePositionAndOrientation(self.hand, pos, q, physicsClientId=self.cid)
        p.resetBaseVelocity(self.hand, [0, 0, 0], [0, 0, 0], physicsClientId=self.cid)
        for j in (0, 1):
            p.resetJointState(self.hand, j, finger_m, physicsClientId=self.cid)
        p.changeConstraint(self.hold, pos, jointChildFrameOrientation=q,
                           maxForce=self.config.hand_max_force_N, physicsClientId=self.cid)

    def _move_tcp(self, T_from: np.ndarray, T_to: np.ndarray, seconds: float) -> float:
        """Drag the hand's constraint along the straight line from T_from to T_to; returns the
        largest hand-box contact force on the way (N), what the operator feels."""
        n = max(1, round(seconds * self.config.time_step_hz))
        q0 = Rotation.from_matrix(T_from[:3, :3])
        q1 = Rotation.from_matrix(T_to[:3, :3])
        peak = 0.0
        for k in range(1, n + 1):
            s = k / n
            s = s * s * (3.0 - 2.0 * s)
            T = np.eye(4)
            T[:3, 3] = (1.0 - s) * T_from[:3, 3] + s * T_to[:3, 3]
            T[:3, :3] = (q0 * Rotation.from_rotvec(s * (q0.inv() * q1).as_rotvec())).as_matrix()
            pos, q = self._hand_from_tcp(T)
            p.changeConstraint(self.hold, pos, jointChildFrameOrientation=q,
                               maxForce=self.config.hand_max_force_N, physicsClientId=self.cid)
            p.stepSimulation(physicsClientId=self.cid)
            contacts = p.getContactPoints(self.hand, self.box, physicsClientId=self.cid)
            peak = max(peak, sum(c[9] for c in contacts))
        self.steps += n
        return peak

    def _tcp_pose(self) -> np.ndarray:
        pos, q = p.getBasePositionAndOrientation(self.hand, physicsClientId=self.cid)
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(q).as_matrix()
        T[:3, 3] = np.asarray(pos) + TCP_OFFSET_M * T[:3, 2]
        return T

    def _place_box(self, dims_m: np.ndarray, T_world_box: np.ndarray) -> None:
        if self.box is not None:
            p.removeBody(self.box, physicsClientId=self.cid)
        cfg = self.config
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=(dims_m / 2).tolist(),
                                     physicsClientId=self.cid)
        q = Rotation.from_matrix(T_world_box[:3, :3]).as_quat().tolist()
        # static while it is "fixed to the platform"; `_release_box` gives it its mass
        self.box = p.createMultiBody(0.0, col, -1, T_world_box[:3, 3].tolist(), q,
                                     physicsClientId=self.cid)
        self.box_mass_kg = float(cfg.box_density_kg_m3 * np.prod(dims_m))
        self.box_inertia = (self.box_mass_kg / 12.0 * ((dims_m**2).sum() - dims_m**2)).tolist()
        p.changeDynamics(self.box, -1, lateralFriction=cfg.box_friction,
                         physicsClientId=self.cid)

    def _release_box(self) -> None:
        p.changeDynamics(self.box, -1, mass=self.box_mass_kg,
                         localInertiaDiagonal=self.box_inertia, physicsClientId=self.cid)

    def _box_pose(self) -> np.ndarray:
        pos, q = p.getBasePositionAndOrientation(self.box, physicsClientId=self.cid)
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(q).as_matrix()
        T[:3, 3] = pos
        return T

    # ------------------------------------------------------------------ the protocol
    def execute(self, dims_m: np.ndarray, face: str, side: str, T_face_hand: np.ndarray, *,
                T_box_error: np.ndarray | None = None, aperture_m: float | None = None,
                lift_m: float | None = None, lift_s: float | None = None) -> Execution:
        """One grasp of the box `dims_m` aimed at `T_face_hand` (face frame): approach along
        the face normal with the jaws at `aperture_m` (None = fully open), close, release the
        box and lift (`lift_m` in `lift_s`, default the config's). `T_box_error` moves the box
        away from where the operator believes it is (the pose the grasp was aimed at)."""
        cfg = self.config
        lift_m = cfg.lift_m if lift_m is None else lift_m
        lift_s = cfg.lift_s if lift_s is None else lift_s
        travel = cfg.finger_travel_m
        opening = 2 * travel if aperture_m is None else min(2 * travel, aperture_m)
        T_box_aim = face_frame(dims_m, face, side) @ T_face_hand
        # the box stands where the hand can reach every face; its grasped face looks sideways or
        # up, so the lift is vertical in the world whatever face is demonstrated
        T_world_believed = np.eye(4)
        T_world_believed[:3, 3] = (0.0, 0.0, 0.5)
        T_world_box = T_world_believed if T_box_error is None else T_world_believed @ T_box_error
        self._place_box(dims_m, T_world_box)
        T_world_aim = T_world_believed @ T_box_aim
        T_pre = geometry.retreat(T_world_aim, cfg.approach_m)
        self._teleport(T_pre, opening / 2)
        self._fingers(opening, cfg.grip_force_N)
        self._step(0.05)
        bump_N = self._move_tcp(T_pre, T_world_aim, cfg.approach_m / cfg.approach_speed_m_s)
        self._fingers(0.0, cfg.grip_force_N)
        self._step(cfg.close_s)
        forced = self._gap_m() > opening + cfg.open_margin_m
        T_box_hand = np.linalg.inv(self._box_pose()) @ self._tcp_pose()
        z0 = self._box_pose()[2, 3]
        self._release_box()
        T_start = self._tcp_pose()
        self._move_tcp(T_start, geometry.lifted(T_start, lift_m), lift_s)
        rise = float(self._box_pose()[2, 3] - z0)
        T_after = np.linalg.inv(self._box_pose()) @ self._tcp_pose()
        slip_mm = 1000.0 * float(np.linalg.norm(T_after[:3, 3] - T_box_hand[:3, 3]))
        gap = self._gap_m()
        lifted = rise >= cfg.success_lift_fraction * lift_m
        apart = gap > cfg.min_gap_m
        blocked = bump_N > cfg.approach_contact_N
        ok = lifted and apart and not blocked and not forced
        reasons = [why for bad, why in ((blocked, f"approach blocked ({bump_N:.0f} N)"),
                                        (forced, "jaws forced open"),
                                        (not lifted, "box not lifted"),
                                        (not apart, "jaws closed")) if bad]
        u, _, vt = np.linalg.svd(T_box_hand[:3, :3])
        T_box_hand[:3, :3] = u @ vt
        return Execution(bool(ok), "; ".join(reasons) or "lifted", rise, gap, bump_N, slip_mm,
                         T_box_hand)

    def attempt(self, spec: DemoSpec, attempt: int = 0, aim: np.ndarray | None = None,
                aperture_m: float | None = None) -> tuple[Demonstration, AttemptLog]:
        """Execute one demonstration of `spec`, aimed at the 6-D face pose `aim` (default the
        scripted `aimed_face_pose`) with the operator's noise and the 180 deg turn half the
        time; the record says whether the box was lifted."""
        cfg = self.config
        dims = np.asarray(spec.box_dims_mm, dtype=float) / 1000.0
        x = tree_input(dims, spec.face, spec.side)
        y = aimed_face_pose(x, cfg) if aim is None else np.array(aim, dtype=float)
        y[:3] += self.rng.normal(0.0, cfg.noise_mm, 3)
        y[3:] += self.rng.normal(0.0, cfg.noise_rad, 3)
        T_face_hand = pose_from_vector(y)
        if self.rng.random() < 0.5:
            flip = np.diag([-1.0, -1.0, 1.0, 1.0])
            T_face_hand = flip @ T_face_hand
        done = self.execute(dims, spec.face, spec.side, T_face_hand, aperture_m=aperture_m)
        demo = Demonstration(
            tuple(dims), spec.face, spec.side, done.T_box_hand, done.ok, "synthetic_sim",
            spec.repetition,
            {"attempt": attempt, "rise_m": done.rise_m, "gap_m": done.gap_m, "seed": cfg.seed,
             "approach_contact_N": done.bump_N, "aimed_y": [float(v) for v in y]},
        )
        return demo, AttemptLog(spec, attempt, done.ok, done.rise_m, done.gap_m, done.reason)

    def run(self, specs: list[DemoSpec]) -> tuple[list[Demonstration], list[AttemptLog]]:
        """Every protocol item, retried up to `max_attempts`; only lifting demos are returned."""
        kept: list[Demonstration] = []
        log: list[AttemptLog] = []
        for spec in specs:
            for k in range(self.config.max_attempts):
                demo, entry = self.attempt(spec, k)
                log.append(entry)
                if demo.success:
                    kept.append(demo)
                    break
        return kept, log

"""Panda hand: pick and lift the 50 mm cube, gap test, gear symmetry, force limit, faults."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from regrasp_cell.sim.cell import SimCell, build_cell
from regrasp_cell.sim.gripper import MAX_WIDTH_M, GripperResult
from regrasp_cell.sim.robot import FINGER_JOINTS
from regrasp_cell.sim.scene import SceneConfig

G = 9.81


def make_world(**kw) -> SimCell:
    return build_cell(SceneConfig(cameras=()), **kw)


def grasp_cube(w: SimCell, name: str = "cube_0", force: float = 20.0, lift: float = 0.15):
    """Approach from above, close, lift; returns the lift's move handle."""
    arm, hand = w.arm, w.gripper
    c, _ = w.world.pose(name)
    assert arm.execute(arm.move_to_pose(c + np.array([0, 0, 0.10]), speed=0.4)).succeeded
    assert arm.execute(arm.move_to_pose(c + np.array([0, 0, 0.004]), speed=0.15)).succeeded
    gh = hand.execute(hand.close(force_N=force))
    assert gh.succeeded, gh.message
    return arm.execute(arm.move_to_pose(c + np.array([0, 0, lift]), speed=0.2))


@pytest.mark.parametrize("seed", [0, 7])
def test_pick_and_lift_the_cube(seed):
    w = make_world(seed=seed)
    size = w.world.hidden.object_size_m
    assert grasp_cube(w).succeeded
    w.physics.step_for(1.0)
    cube, _ = w.world.pose("cube_0")
    tool, _ = w.arm.tool_pose()
    assert cube[2] > size / 2 + 0.12  # lifted off the table
    assert np.linalg.norm(cube - tool) < 0.01  # and it sits between the fingers
    assert w.gripper.object_held()
    # the pads are apart by the cube's width (plus contact penetration of about F / k)
    assert w.gripper.gap_m() == pytest.approx(size, abs=2e-3)
    # motor effort equals the commanded force times this trial's hidden force scale
    assert w.gripper.effort() == pytest.approx(20.0 * w.world.hidden.gripper_force_scale, rel=0.1)
    # held still for 2 s: no creep (gear constraint)
    rel0 = cube - tool
    w.physics.step_for(2.0)
    rel1 = w.world.pose("cube_0")[0] - w.arm.tool_pose()[0]
    assert np.linalg.norm(rel1 - rel0) < 5e-4
    # open: the cube drops back to the table and the test says "not held"
    w.gripper.execute(w.gripper.open())
    w.physics.step_for(1.0)
    assert not w.gripper.object_held()
    assert w.world.pose("cube_0")[0][2] == pytest.approx(size / 2, abs=2e-3)
    w.close()


def test_gear_constraint_keeps_fingers_symmetric():
    w = make_world(nominal=True)
    cid, body = w.physics.client_id, w.arm.body_id
    info = p.getConstraintInfo(w.gripper.gear, physicsClientId=cid)
    assert info[4] == p.JOINT_GEAR and (info[1], info[3]) == FINGER_JOINTS
    # push one finger off-centre: the cube grasped off-centre must not make the fingers unequal
    c, _ = w.world.pose("cube_0")
    arm = w.arm
    assert arm.execute(arm.move_to_pose(c + np.array([0, 0.008, 0.10]), speed=0.4)).succeeded
    assert arm.execute(arm.move_to_pose(c + np.array([0, 0.008, 0.004]), speed=0.15)).succeeded
    h = w.gripper.close(force_N=20.0)
    asym = []
    while not h.done:
        w.physics.step(2)
        q = w.gripper.finger_positions()
        asym.append(abs(q[0] - q[1]))
    assert max(asym) < 1.5e-3
    assert w.gripper.object_held()
    q = [s[0] for s in p.getJointStates(body, list(FINGER_JOINTS), physicsClientId=cid)]
    assert abs(q[0] - q[1]) < 5e-4
    w.close()


def test_closing_on_nothing_is_not_held():
    w = make_world(nominal=True)
    hand = w.gripper
    assert hand.gap_m() == pytest.approx(MAX_WIDTH_M, abs=1e-3)
    assert not hand.object_held()  # open
    h = hand.execute(hand.close(force_N=10.0))
    assert h.code == GripperResult.SUCCEEDED
    assert hand.gap_m() < 2e-3
    assert not hand.object_held()
    h = hand.execute(hand.open(0.05))
    assert hand.gap_m() == pytest.approx(0.05, abs=1e-3)
    for joint in FINGER_JOINTS:  # closed past the limit by solver slack (seen in a campaign)
        p.resetJointState(w.arm.body_id, joint, -2e-8, physicsClientId=w.physics.client_id)
    assert hand.gap_m() == 0.0
    w.close()


def test_grip_holds_only_above_the_coulomb_limit():
    """Two pads with friction mu hold mass m iff 2 mu F > m g (mu = product of coefficients)."""
    w = make_world(nominal=True)
    # panda.urdf fingers have lateral friction 1.0
    mu = 1.0 * w.world.hidden.object_lateral_friction
    force = 10.0
    m_limit = 2 * mu * force / G
    light = w.world.spawn("cube", (0.32, 0.06, 0.025), mass_kg=0.6 * m_limit, name="light")
    heavy = w.world.spawn("cube", (0.32, -0.07, 0.025), mass_kg=1.6 * m_limit, name="heavy")
    results = {}
    for name in (light, heavy):
        c0, _ = w.world.pose(name)
        grasp_cube(w, name, force=force, lift=0.12)
        w.physics.step_for(1.0)
        results[name] = w.world.pose(name)[0][2] - c0[2]
        w.gripper.execute(w.gripper.open())
        w.physics.step_for(0.5)
    assert results[light] > 0.10
    assert results[heavy] < 0.02
    w.close()


def test_bad_commands_and_ignored_command_fault():
    w = make_world(nominal=True)
    hand = w.gripper
    assert hand.close(force_N=500.0).code == GripperResult.INVALID
    assert hand.close(width_m=-0.01).code == GripperResult.INVALID
    assert hand.open(float("nan")).code == GripperResult.INVALID
    assert not hand.busy
    w.world.inject_gripper_ignore()
    h = hand.execute(hand.close())
    assert h.done and "ignored" in h.message
    assert hand.gap_m() == pytest.approx(MAX_WIDTH_M, abs=1e-3)  # nothing moved
    h = hand.execute(hand.close())
    assert hand.gap_m() < 2e-3  # the fault was one-shot
    # a new command preempts a running one
    a = hand.open()
    w.physics.step(5)
    b = hand.close()
    assert a.code == GripperResult.PREEMPTED and not b.done
    hand.execute(b)
    assert b.succeeded
    w.close()


def test_a_finished_gripper_command_ends_the_tick_at_its_step():
    w = make_world(nominal=True)
    h = w.gripper.close(force_N=10.0)
    steps = w.physics.tick(240 * 30)
    assert h.done and h.code == GripperResult.SUCCEEDED, h.message
    assert steps < 240 * 5
    assert w.physics.time_ns - h.end_time_ns <= 1_000_000_000 // w.physics.rate_hz + 1  # one step
    w.close()


def shift_in_hand(seed: int, *, target_dxyz: tuple[float, float, float], speed: float,
                  angular_speed: float) -> tuple[float, float, bool]:
    """Grasp cube_0 top-down 15 mm below its top, lift it, then move the hand by `target_dxyz`
    from the cube's place while turning a quarter turn: (shift in the hand in mm, in deg,
    still held)."""
    from scipy.spatial.transform import Rotation

    from regrasp_cell.sim.robot import TOP_DOWN_XYZW

    w = make_world(seed=seed)
    arm, hand = w.arm, w.gripper
    c, _ = w.world.pose("cube_0")
    assert arm.execute(arm.move_to_pose(c + np.array([0, 0, 0.10]), speed=0.4)).succeeded
    assert arm.execute(arm.move_to_pose(c + np.array([0, 0, 0.01]), speed=0.15)).succeeded
    assert hand.execute(hand.close(force_N=20.0)).succeeded
    assert arm.execute(arm.move_to_pose([c[0], c[1], 0.2], speed=0.2)).succeeded
    w.physics.step(60)

    def in_hand():
        hp, hq = arm.tool_pose()
        cp, cq = w.world.pose("cube_0")
        Rh = Rotation.from_quat(hq)
        return Rh.inv().apply(cp - hp), Rh.inv() * Rotation.from_quat(cq)

    d0, r0 = in_hand()
    turned = (Rotation.from_euler("z", np.pi / 2) * Rotation.from_quat(TOP_DOWN_XYZW)).as_quat()
    target = np.array([c[0], c[1], 0.0]) + np.array(target_dxyz)
    assert arm.execute(arm.move_to_pose(target, turned, speed=speed,
                                        angular_speed=angular_speed)).succeeded
    w.physics.step(60)
    d1, r1 = in_hand()
    held = hand.object_held()
    w.close()
    return (float(np.linalg.norm(d1 - d0) * 1e3),
            float(np.degrees((r0.inv() * r1).magnitude())), held)


def assert_no_more_shift(slow: list, fast: list, mm: float, deg: float) -> None:
    assert all(held for *_, held in slow + fast)
    assert np.mean([m for m, _, _ in fast]) <= np.mean([m for m, _, _ in slow]) + mm
    assert np.mean([d for _, d, _ in fast]) <= np.mean([d for _, d, _ in slow]) + deg


def test_a_held_cube_moves_no_more_in_the_hand_when_turned_at_2_rad_s():
    """Why the regrasp cell turns a held cube at 2 rad/s (its angular_speed_rad_s): the cube
    shifts in the hand during an in-hand view move as much at 2 as at 1 rad/s."""
    view = (-0.05, 0.0, 0.25)
    slow = [shift_in_hand(seed, target_dxyz=view, speed=0.2, angular_speed=1.0)
            for seed in range(3)]
    fast = [shift_in_hand(seed, target_dxyz=view, speed=0.2, angular_speed=2.0)
            for seed in range(3)]
    assert_no_more_shift(slow, fast, mm=0.5, deg=2.0)


def test_a_cube_carried_from_the_queue_moves_no_more_in_the_hand_at_0_4_m_s():
    """Why the regrasp cell carries a queue cube at 0.4 m/s (queue_carry_speed_m_s): over the
    long carry to the in-hand view the cube shifts in the hand as much as at 0.2 m/s."""
    carry = (0.10, 0.45, 0.20)
    slow = [shift_in_hand(seed, target_dxyz=carry, speed=0.2, angular_speed=2.0)
            for seed in range(2)]
    fast = [shift_in_hand(seed, target_dxyz=carry, speed=0.4, angular_speed=2.0)
            for seed in range(2)]
    assert_no_more_shift(slow, fast, mm=0.5, deg=2.0)

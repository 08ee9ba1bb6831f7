"""Panda arm: IK accuracy, batch reachability, moves and their result codes."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest
from scipy.spatial.transform import Rotation

from regrasp_cell.sim.cell import SimCell, build_cell
from regrasp_cell.sim.robot import ARM_JOINTS, TOOL_LINK, TOP_DOWN_XYZW, MoveResult, quat_angle
from regrasp_cell.sim.scene import CubeQueueConfig, SceneConfig, TableConfig


def make_world(**kw) -> SimCell:
    return build_cell(SceneConfig(cameras=()), **kw)


@pytest.fixture
def world():
    w = make_world(nominal=True)
    yield w
    w.close()


def world_tool_pose(w: SimCell, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tool pose by forward kinematics in the physics client itself (not the IK twin)."""
    w.arm.set_joint_positions(q)
    ls = p.getLinkState(w.arm.body_id, TOOL_LINK, computeForwardKinematics=True,
                        physicsClientId=w.physics.client_id)
    return np.array(ls[4]), np.array(ls[5])


def test_ik_is_accurate_on_random_reachable_targets(world):
    """Targets made by FK of random joint configurations are reachable by construction."""
    rng = np.random.default_rng(11)
    arm = world.arm
    targets = []
    while len(targets) < 40:
        q = np.clip(arm.rest_q + rng.uniform(-0.7, 0.7, 7), arm.lower + 0.05, arm.upper - 0.05)
        pos, orn = world_tool_pose(world, q)
        if pos[2] > 0.03 and 0.3 < np.hypot(pos[0], pos[1]) < 0.75:
            targets.append((pos, orn))
    world.arm.set_joint_positions(arm.rest_q)
    pos_err, ang_err = [], []
    for pos, orn in targets:
        sol = arm.inverse_kinematics(pos, orn)
        assert sol.within_limits
        fp, fq = world_tool_pose(world, sol.q)
        pos_err.append(np.linalg.norm(fp - pos))
        ang_err.append(quat_angle(fq, orn))
    assert max(pos_err) <= 1.5e-3
    assert np.median(pos_err) <= 0.2e-3
    assert max(ang_err) <= math.radians(1.0)


def test_forward_kinematics_answers_each_pose_afresh_and_its_copies_are_the_callers(world):
    """The twin's last pose is kept for IK's second question: a kept answer must be the pose
    of the q asked (also after the twin was set elsewhere by IK), and a caller's edit of the
    arrays it got must not reach the next answer."""
    arm = world.arm
    rng = np.random.default_rng(3)
    qs = [np.clip(arm.rest_q + rng.uniform(-0.5, 0.5, 7), arm.lower, arm.upper) for _ in range(3)]
    fresh = [world_tool_pose(world, q) for q in qs]
    for q, (pos, orn) in zip([*qs, qs[0], qs[0]], [*fresh, fresh[0], fresh[0]], strict=True):
        fp, fq = arm.forward_kinematics(q)
        np.testing.assert_allclose(fp, pos, atol=1e-12)
        assert quat_angle(fq, orn) < 1e-9
        fp += 1.0
        fq[:] = 0.0
    arm.inverse_kinematics(fresh[1][0], fresh[1][1])
    fp, _ = arm.forward_kinematics(qs[0])
    np.testing.assert_allclose(fp, fresh[0][0], atol=1e-12)


def test_batch_reachability_over_the_workspace(world):
    rng = np.random.default_rng(5)
    n = 60
    P = np.column_stack([rng.uniform(0.3, 0.65, n), rng.uniform(-0.3, 0.3, n),
                         rng.uniform(0.03, 0.4, n)])
    yaw = Rotation.from_euler("z", rng.uniform(-np.pi / 2, np.pi / 2, (n, 1)))
    tilt = Rotation.from_rotvec(np.column_stack([rng.uniform(-0.3, 0.3, (n, 2)), np.zeros(n)]))
    Q = (yaw * tilt * Rotation.from_quat(TOP_DOWN_XYZW)).as_quat()
    # append clearly unreachable poses: too far, under the base, NaN
    P = np.vstack([P, [[1.5, 0.0, 0.3], [0.0, 0.0, -0.5], [np.nan, 0.0, 0.2]]])
    Q = np.vstack([Q, np.tile(TOP_DOWN_XYZW, (3, 1))])
    res = world.arm.reachability(P, Q)
    assert res.reachable.shape == (n + 3,)
    assert res.reachable[:n].mean() >= 0.95
    assert not res.reachable[n:].any()
    # every pose called reachable really is reached in the physics world
    for i in np.flatnonzero(res.reachable)[:25]:
        fp, fq = world_tool_pose(world, res.q[i])
        assert np.linalg.norm(fp - P[i]) <= 1.5e-3
        assert np.linalg.norm(fp - P[i]) == pytest.approx(res.position_error_m[i], abs=1e-5)
        assert quat_angle(fq, Q[i]) <= math.radians(1.0)
        assert np.all(res.q[i] >= world.arm.lower) and np.all(res.q[i] <= world.arm.upper)
    with pytest.raises(ValueError, match="positions"):
        world.arm.reachability(np.zeros((3, 2)), np.zeros((3, 4)))


def test_cartesian_move_reaches_target_along_a_straight_line(world):
    arm = world.arm
    start, _ = arm.tool_pose()
    goal = np.array([0.5, 0.15, 0.25])
    orn = Rotation.from_euler("z", 0.4) * Rotation.from_quat(TOP_DOWN_XYZW)
    h = arm.move_to_pose(goal, orn.as_quat(), speed=0.25)
    assert not h.done and arm.busy
    dev = []
    u = (goal - start) / np.linalg.norm(goal - start)
    while not h.done and world.physics.time_s < 10:
        world.physics.step(4)
        pos, _ = arm.tool_pose()
        rel = pos - start
        dev.append(np.linalg.norm(rel - np.dot(rel, u) * u))
    assert h.code == MoveResult.SUCCEEDED, h.message
    pos, q = arm.tool_pose()
    assert np.linalg.norm(pos - goal) <= 1.5e-3
    assert quat_angle(q, orn.as_quat()) <= math.radians(1.0)
    assert max(dev) <= 3e-3
    # duration follows the requested peak speed (quintic profile: T = 1.875 d / v)
    duration = (h.end_time_ns - h.start_time_ns) * 1e-9
    expected = 1.875 * np.linalg.norm(goal - start) / 0.25
    assert expected <= duration <= expected + 1.0
    assert not arm.busy


def test_joint_move_reaches_joint_target(world):
    arm = world.arm
    target = arm.rest_q + np.array([0.3, 0.2, -0.2, 0.3, 0.1, -0.2, 0.4])
    h = arm.execute(arm.move_to_joints(target, speed=0.8))
    assert h.code == MoveResult.SUCCEEDED, h.message
    np.testing.assert_allclose(arm.joint_positions(), target, atol=1e-3)
    st = arm.joint_state()
    assert st.names[0] == "panda_joint1" and st.position.shape == (7,)
    assert np.max(np.abs(st.velocity)) < 0.01
    full = arm.joint_state(include_fingers=True)
    assert full.names[-2:] == ("panda_finger_joint1", "panda_finger_joint2")
    assert full.position[-2:].sum() == pytest.approx(world.gripper.gap_m())


def test_move_result_codes_for_bad_requests(world):
    arm = world.arm
    assert arm.move_to_pose((1.4, 0.0, 0.3)).code == MoveResult.UNREACHABLE
    assert arm.move_to_pose((0.5, 0.0, -0.2)).code == MoveResult.UNREACHABLE
    assert arm.move_to_pose((math.nan, 0.0, 0.3)).code == MoveResult.INVALID
    assert arm.move_to_pose((0.5, 0.0, 0.3), (0, 0, 0, 0)).code == MoveResult.INVALID
    assert arm.move_to_pose((0.5, 0.0, 0.3), speed=-1.0).code == MoveResult.INVALID
    assert arm.move_to_pose("abc").code == MoveResult.INVALID
    assert arm.move_to_joints([0.0] * 6).code == MoveResult.INVALID
    assert arm.move_to_joints([0.0, 0, 0, 0.5, 0, 0, 0]).code == MoveResult.UNREACHABLE
    assert not arm.busy and world.physics.time_ns == 0
    # a target the arm can touch only with a wrist it does not have: IK fails, no motion
    h = arm.move_to_pose((0.05, 0.0, 0.9), TOP_DOWN_XYZW)
    assert h.code in (MoveResult.UNREACHABLE, MoveResult.IK_FAILED)
    first = arm.move_to_pose((0.5, 0.1, 0.3))
    second = arm.move_to_pose((0.5, -0.1, 0.3))
    assert second.code == MoveResult.BUSY and second.done
    assert arm.execute(first).code == MoveResult.SUCCEEDED


def test_move_into_the_platform_reports_collision(world):
    arm = world.arm
    pl = world.world.config.platform
    x, y = pl.center_xy
    assert arm.execute(arm.move_to_pose((x, y, pl.size[2] + 0.12), speed=0.3)).succeeded
    h = arm.execute(arm.move_to_pose((x, y, pl.size[2] - 0.03), speed=0.1))
    assert h.code == MoveResult.COLLISION, h.message
    assert "platform" in h.message
    world.physics.step(120)
    pos, _ = arm.tool_pose()
    assert pos[2] > pl.size[2] - 0.01  # it stopped on the platform instead of pushing through
    # it backed off instead of staying pressed on the platform, so the next move away works
    assert arm._in_collision() == ""
    assert arm.execute(arm.move_to_pose((x, y, pl.size[2] + 0.12), speed=0.1)).succeeded


def test_an_arm_left_pressed_on_the_platform_can_move_off_it(world):
    # a campaign once ended with every move failing: the arm held pressed on the platform
    # (42 N) and each new move, home included, tripped the reflex at its first step
    arm = world.arm
    pl = world.world.config.platform
    x, y = pl.center_xy
    assert arm.execute(arm.move_to_pose((x, y, pl.size[2] + 0.12), speed=0.3)).succeeded
    arm.collision_force_N = 1e9  # no reflex: push into the platform and stay there
    arm.execute(arm.move_to_pose((x, y, pl.size[2] - 0.03), speed=0.1, timeout_s=2.0))
    arm.collision_force_N = 30.0
    assert "platform" in arm._in_collision()
    # further into it the arm cannot get (its motors already saturate): not a success
    deeper = arm.execute(arm.move_to_pose((x + 0.02, y, pl.size[2] - 0.05), speed=0.1))
    assert deeper.code in (MoveResult.COLLISION, MoveResult.TIMEOUT), deeper.message
    assert "platform" in arm._in_collision()
    away = arm.execute(arm.move_to_pose((x, y, pl.size[2] + 0.12), speed=0.1))
    assert away.succeeded, away.message
    assert arm._in_collision() == ""


def test_a_foam_covered_table_lets_the_hand_push_in_down_to_its_base():
    # paper 001's floor: the fingers may go under the surface objects rest on, to the base
    def press(foam_depth_m: float, z: float) -> tuple[MoveResult, str, float]:
        w = build_cell(SceneConfig(cameras=(), platform=None, cubes=CubeQueueConfig(count=0),
                                 table=TableConfig(foam_depth_m=foam_depth_m)), nominal=True)
        try:
            arm = w.arm
            assert arm.execute(arm.move_to_pose((0.5, 0.0, 0.1), speed=0.3)).succeeded
            h = arm.execute(arm.move_to_pose((0.5, 0.0, z), speed=0.1))
            return h.code, h.message, float(arm.tool_pose()[0][2])
        finally:
            w.close()

    code, message, _ = press(0.0, 0.0)
    assert code == MoveResult.COLLISION and "table" in message  # rigid: fingertips hit it
    assert press(0.0, -0.01)[0] == MoveResult.UNREACHABLE
    code, message, z = press(0.04, -0.02)
    assert code == MoveResult.SUCCEEDED, message
    assert z == pytest.approx(-0.02, abs=0.002)
    code, message, z = press(0.04, -0.04)
    assert code == MoveResult.COLLISION and "foam_base" in message
    assert z > -0.04
    with pytest.raises(ValueError, match="foam_depth_m"):
        SceneConfig(table=TableConfig(foam_depth_m=-0.01)).validate()


def test_timeout_when_the_target_cannot_be_tracked(world):
    arm = world.arm
    h = arm.move_to_pose((0.5, 0.0, 0.2), speed=0.3, timeout_s=0.2)
    arm.execute(h)
    assert h.code == MoveResult.TIMEOUT
    assert (h.end_time_ns - h.start_time_ns) == pytest.approx(0.2e9, abs=1e7)


def test_actuation_noise_is_hidden_and_reproducible():
    a, b = make_world(seed=21), make_world(seed=21)
    sig = a.world.hidden.actuation_sigma_m
    assert sig > 0
    goal = np.array([0.45, 0.0, 0.2])
    ends = []
    for w in (a, b):
        assert w.arm.execute(w.arm.move_to_pose(goal, speed=0.3)).succeeded
        ends.append(w.arm.tool_pose()[0])
    np.testing.assert_array_equal(ends[0], ends[1])
    assert 0 < np.linalg.norm(ends[0] - goal) < 6 * sig + 1e-3
    for w in (a, b):
        w.close()


def test_joint_indices_are_the_panda_arm_joints(world):
    cid = world.physics.client_id
    names = [p.getJointInfo(world.arm.body_id, j, physicsClientId=cid)[1].decode()
             for j in ARM_JOINTS]
    assert names == [f"panda_joint{i}" for i in range(1, 8)]


def test_reset_cancels_a_running_move_and_restores_the_rest_pose(world):
    arm = world.arm
    h = arm.move_to_pose((0.5, 0.1, 0.3))
    world.physics.step(30)
    g = world.gripper.close()
    world.reset()
    assert h.done and h.code == MoveResult.CANCELED
    assert g.done and not arm.busy and not world.gripper.busy
    np.testing.assert_allclose(arm.joint_positions(), arm.rest_q, atol=1e-9)
    assert arm.execute(arm.move_to_pose((0.5, 0.1, 0.3))).succeeded


def test_a_finished_move_ends_the_tick_at_its_step(world):
    """The arm signals its move's end, so a long tick stops one step after it (the driver can
    answer at once instead of after the rest of the tick)."""
    arm = world.arm
    start, _ = arm.tool_pose()
    h = arm.move_to_pose(start + np.array([0.0, 0.05, -0.03]), speed=0.25)
    steps = world.physics.tick(240 * 30)
    assert h.done and h.code == MoveResult.SUCCEEDED, h.message
    assert steps < 240 * 5
    one_step_ns = 1_000_000_000 // world.physics.rate_hz + 1
    assert world.physics.time_ns - h.end_time_ns <= one_step_ns
    assert world.physics.tick(24) == 24  # nothing running: a full tick

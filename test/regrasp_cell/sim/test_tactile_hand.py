"""Four-finger tactile hand: kinematics, virtual spring, sensing, grasp-and-lift."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pybullet_data
import pytest
from scipy.spatial.transform import Rotation

from regrasp_cell.sim import objects as cat
from regrasp_cell.sim.physics import Physics
from regrasp_cell.sim.tactile_hand import N_FINGERS, HandConfig, TactileHand

G = 9.81


@pytest.fixture
def physics():
    ph = Physics(240, solver_iterations=50, gravity_m_s2=-G)
    # pybullet's default pair order, as these tests were tuned with (the cell sorts the pairs)
    pb.setPhysicsEngineParameter(deterministicOverlappingPairs=0, physicsClientId=ph.client_id)
    pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=ph.client_id)
    pb.loadURDF("plane.urdf", physicsClientId=ph.client_id)
    yield ph
    ph.close()


@pytest.fixture
def client(physics):
    return physics.client_id


def run(cid: int, hand: TactileHand, steps: int, log=None) -> None:
    for _ in range(steps):
        hand.step()
        pb.stepSimulation(physicsClientId=cid)
        if log is not None:
            log.append(hand.tactile())


def cylinder(cid: int, radius: float, height: float, mass: float, friction: float = 0.8) -> int:
    col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=radius, height=height,
                                  physicsClientId=cid)
    body = pb.createMultiBody(mass, col, -1, [0, 0, height / 2], physicsClientId=cid)
    pb.changeDynamics(body, -1, lateralFriction=friction, physicsClientId=cid)
    return body


def test_jacobian_matches_finite_differences(physics, client):
    q_hand = Rotation.from_euler("xyz", [2.6, 0.3, -0.7]).as_quat()
    hand = TactileHand(physics, [0.1, 0.2, 0.6], q_hand)
    rng = np.random.default_rng(0)
    q = rng.uniform(-0.3, 0.8, size=(N_FINGERS, 4))
    for f in range(N_FINGERS):
        for j, jid in enumerate(hand.finger_joints[f]):
            pb.resetJointState(hand.body_id, jid, q[f, j], physicsClientId=client)
    origins, axes, _, tips = hand._kinematics()
    J = hand._jacobians(origins, axes, tips[:, None, :])[:, 0]
    eps = 1e-4  # link positions come back with float32-level noise; central differences
    for f in range(N_FINGERS):
        for j, jid in enumerate(hand.finger_joints[f]):
            pb.resetJointState(hand.body_id, jid, q[f, j] + eps, physicsClientId=client)
            plus = hand.fingertip_positions()[f]
            pb.resetJointState(hand.body_id, jid, q[f, j] - eps, physicsClientId=client)
            minus = hand.fingertip_positions()[f]
            pb.resetJointState(hand.body_id, jid, q[f, j], physicsClientId=client)
            np.testing.assert_allclose(J[f, :, j], (plus - minus) / (2 * eps), atol=2e-4)


def test_move_to_follows_the_target_at_bounded_speed(physics, client):
    hand = TactileHand(physics, [0, 0, 0.5])
    run(client, hand, 24)
    goal = np.array([0.1, -0.05, 0.45])
    q_goal = Rotation.from_euler("xyz", [np.pi, 0, 0.4]).as_quat()
    hand.move_to(goal, q_goal, speed_m_s=0.2)
    run(client, hand, 24)  # 0.1 s: at most 20 mm along the way
    p, _ = hand.pose()
    assert np.linalg.norm(p - [0, 0, 0.5]) < 0.02 + 2e-3
    assert hand.is_moving
    run(client, hand, 240)
    p, q = hand.pose()
    assert not hand.is_moving
    assert np.linalg.norm(p - goal) < 2e-3
    assert (Rotation.from_quat(q).inv() * Rotation.from_quat(q_goal)).magnitude() < 0.01


def test_stop_holds_the_palm_and_the_fingers_where_they_are(physics, client):
    hand = TactileHand(physics, [0, 0, 0.5])
    run(client, hand, 30)
    hand.move_to([0.2, 0.0, 0.5], speed_m_s=0.1)
    hand.close(threshold_N=0.3, grasp_force_N=5.0)
    run(client, hand, 48)  # 0.2 s into a 2 s move and a close that takes longer
    assert hand.is_moving and hand.state == "closing"
    hand.stop()
    assert not hand.is_moving and hand.state == "stopped"
    p_stop, q_stop = hand.pose()[0], hand.joint_positions()
    run(client, hand, 240)
    # the palm settles where its target was at the stop (20 mm on), the fingers do not close
    assert np.linalg.norm(hand.pose()[0] - p_stop) < 3e-3
    assert abs(hand.pose()[0][0] - 0.02) < 3e-3
    np.testing.assert_allclose(hand.joint_positions(), q_stop, atol=0.02)
    assert hand.state == "stopped" and not hand.fingers_in_spring.any()
    # a stopped hand takes the next command
    hand.open()
    run(client, hand, 240)
    assert hand.state == "open"


def test_no_object_no_contacts(physics, client):
    hand = TactileHand(physics, [0, 0, 0.4])
    log: list = []
    run(client, hand, 30, log)
    hand.close(threshold_N=0.3, grasp_force_N=5.0)
    run(client, hand, 240 * 3, log)
    assert hand.state == "grasping"
    assert not hand.fingers_in_spring.any()  # nothing was touched, so no spring engaged
    assert all(not r.in_contact.any() and np.abs(r.forces).max() == 0 for r in log)
    assert all(len(p) == 0 for p in log[-1].contact_points)
    # the fingers closed far past where any object would have stopped them
    assert (hand.joint_positions()[:, 1] > 1.2).all()


@pytest.mark.parametrize("frame", ["centroid", "midpoint"])
def test_virtual_spring_forces_are_internal_and_scaled_to_the_grasp_force(physics, client, frame):
    body = cylinder(client, 0.03, 0.2, 0.2)
    hand = TactileHand(physics, [0, 0, 0.23], config=HandConfig(virtual_frame=frame))
    run(client, hand, 30)
    hand.close(threshold_N=0.3, grasp_force_N=4.0)
    for _ in range(240 * 2):
        run(client, hand, 1)
        if hand.state == "grasping":
            break
    assert hand.fingers_in_spring.sum() >= 3
    tips = hand.fingertip_positions()
    f = hand.spring_forces(tips)
    on = hand.fingers_in_spring
    # eq. 1 with the virtual frame at the fingertips' centroid and L = 0: internal forces
    np.testing.assert_allclose(f.sum(0), 0, atol=1e-9)
    # K was set one step earlier so that the mean fingertip force was the grasp force
    assert np.linalg.norm(f[on], axis=1).mean() == pytest.approx(4.0, rel=0.02)
    if frame == "centroid":
        p_v, k = tips[on].mean(0), np.ones(N_FINGERS)
    else:
        assert on[0]
        fingers = on & (np.arange(N_FINGERS) > 0)
        p_v = 0.5 * (tips[0] + tips[fingers].mean(0))
        k = np.r_[fingers.sum(), np.ones(N_FINGERS - 1)]
    for i in np.flatnonzero(on):
        # eq. 1 with L_i = 0: K_i (p_v - p_i)
        np.testing.assert_allclose(f[i], k[i] * hand._K * (p_v - tips[i]), rtol=1e-9)
    assert pb.getBasePositionAndOrientation(body, physicsClientId=client)[0][2] < 0.11


@pytest.mark.parametrize(("radius", "mass"), [(0.03, 0.2), (0.04, 0.3)])
def test_grasp_lift_cylinder_fingertip_forces_carry_its_weight(physics, client, radius, mass):
    height = 0.2
    body = cylinder(client, radius, height, mass)
    hand = TactileHand(physics, [0, 0, height + 0.03])
    run(client, hand, 30)
    hand.close(threshold_N=0.3, grasp_force_N=5.0)
    run(client, hand, 240)
    assert hand.state == "grasping"
    reading = hand.tactile(exclude_bodies=())
    assert 3 <= reading.in_contact.sum() <= 4
    z0 = pb.getBasePositionAndOrientation(body, physicsClientId=client)[0][2]
    hand.lift(0.10, speed_m_s=0.1)
    run(client, hand, 240 * 2)
    z1 = pb.getBasePositionAndOrientation(body, physicsClientId=client)[0][2]
    assert z1 - z0 > 0.08  # lifted with the hand (it may slip a little)
    # held still in the air: the fingertips' vertical forces balance the weight
    log: list = []
    run(client, hand, 60, log)
    fz = np.mean([r.forces[:, 2].sum() for r in log])
    assert fz == pytest.approx(-mass * G, rel=0.1)
    r = log[-1]
    assert 3 <= r.in_contact.sum() <= 4
    for f in np.flatnonzero(r.in_contact):
        # per-contact forces add up to the reading; normals point from the tip into the object
        np.testing.assert_allclose(r.contact_forces[f].sum(0), r.forces[f], atol=1e-9)
        assert (r.contact_bodies[f] == body).all()
        tip = r.fingertip_positions[f]
        to_obj = np.array([0.0, 0.0, 0.0])
        to_obj[:2] = pb.getBasePositionAndOrientation(body, physicsClientId=client)[0][:2]
        to_obj[:2] -= tip[:2]
        assert (r.contact_normals[f][:, :2] @ to_obj[:2] > 0).all()
    # opening drops it
    hand.open()
    run(client, hand, 240)
    assert pb.getBasePositionAndOrientation(body, physicsClientId=client)[0][2] < z1 - 0.05
    assert not hand.tactile().in_contact.any()


def test_grasp_and_lift_the_catalog_bottle(physics, client):
    spec = cat.object_spec("bottle")
    body = cat.build_object(client, "bottle", [0, 0, spec.rest_height_m],
                            Rotation.from_euler("z", np.pi / 2).as_quat())
    hand = TactileHand(physics, [0, 0, spec.dimensions_m[2] + 0.03])
    run(client, hand, 30)
    hand.close(threshold_N=0.3, grasp_force_N=5.0)
    run(client, hand, 240)
    assert hand.tactile().in_contact.sum() >= 3
    z0 = pb.getBasePositionAndOrientation(body, physicsClientId=client)[0][2]
    hand.lift(0.10)
    run(client, hand, 240 * 2)
    z1 = pb.getBasePositionAndOrientation(body, physicsClientId=client)[0][2]
    assert z1 - z0 > 0.08
    log: list = []
    run(client, hand, 60, log)
    fz = np.mean([r.forces[:, 2].sum() for r in log])
    assert fz == pytest.approx(-spec.nominal_mass_kg * G, rel=0.1)


def test_bad_commands_raise_value_error(physics, client):
    hand = TactileHand(physics, [0, 0, 0.4])
    with pytest.raises(ValueError, match="position"):
        hand.move_to([0, np.nan, 0.3])
    with pytest.raises(ValueError, match="orientation"):
        hand.move_to([0, 0, 0.3], [0, 0, 0, 0])
    with pytest.raises(ValueError, match="threshold_N"):
        hand.close(threshold_N=-1.0)
    with pytest.raises(ValueError, match="grasp_force_N"):
        hand.close(grasp_force_N=float("inf"))
    with pytest.raises(ValueError, match="height_m"):
        hand.lift(float("nan"))

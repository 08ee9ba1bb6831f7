"""SimWorld's drawn faults: seeded per trial, at their rates, reported, none at rate 0."""

from __future__ import annotations

import numpy as np
import pytest

from regrasp_cell.sim.cell import build_cell
from regrasp_cell.sim.scene import SceneConfig
from regrasp_cell.sim.world import FaultConfig, FaultEvent, FaultKind

CAMERAS = ["cam0", "cam1", "cam2", "cam3"]


@pytest.fixture
def cell():
    built = build_cell(SceneConfig(cameras=(), with_robot=False), seed=3)
    yield built
    built.close()


def record(world) -> list[FaultEvent]:
    events: list[FaultEvent] = []
    world.fault_listener = events.append
    return events


def draws(world, n: int = 50) -> list[tuple]:
    """What n rounds of every drawn fault give: (camera drops, ignore, slow, drop)."""
    return [(tuple(world.take_camera_drops(CAMERAS)), world.take_gripper_ignore(),
             world.take_slow_driver("driver"), world.take_message_drop("/clock"))
            for _ in range(n)]


def test_zero_rates_draw_and_report_nothing(cell):
    world = cell.world
    events = record(world)
    state = world._fault_rng.bit_generator.state
    assert not any(any(row[0]) or any(row[1:]) for row in draws(world, 200))
    world.rerandomize(8)
    assert world.faults.nudge_due_ns is None
    assert events == []
    assert world._fault_rng.bit_generator.state != state  # reseeded by the trial's seed ...
    state = world._fault_rng.bit_generator.state
    draws(world, 20)
    assert world._fault_rng.bit_generator.state == state  # ... but never drawn from


def test_faults_are_a_function_of_the_trial_seed(cell):
    world = cell.world
    world.configure_faults(FaultConfig(camera_drop_per_frame=0.3, gripper_ignore_per_command=0.3,
                                       slow_driver_per_command=0.3,
                                       dropped_message_per_message=0.3))
    world.rerandomize(11)
    first = draws(world)
    world.rerandomize(12)
    other = draws(world)
    world.rerandomize(11)
    assert draws(world) == first
    assert other != first


def test_rates_are_kept_and_every_fault_is_reported_with_its_count(cell):
    world = cell.world
    world.configure_faults(FaultConfig(camera_drop_per_frame=0.25,
                                       gripper_ignore_per_command=0.1))
    events = record(world)
    rows = draws(world, 2000)
    frames = np.array([row[0] for row in rows])
    ignored = np.array([row[1] for row in rows])
    assert abs(frames.mean() - 0.25) < 0.02  # 8000 frames: sd 0.005
    assert abs(ignored.mean() - 0.1) < 0.02  # 2000 commands: sd 0.007
    assert not any(row[2] or row[3] for row in rows)
    drops = [e for e in events if e.kind is FaultKind.CAMERA_DROP]
    assert len(drops) == frames.sum() and [e.count for e in drops] == list(
        range(1, len(drops) + 1))
    assert all(e.drawn for e in events)
    assert sum(e.kind is FaultKind.GRIPPER_IGNORE for e in events) == ignored.sum()


def test_armed_faults_are_reported_as_requested(cell):
    world = cell.world
    events = record(world)
    world.inject_gripper_ignore(2)
    assert [world.take_gripper_ignore() for _ in range(3)] == [True, True, False]
    world.inject_camera_drop()
    assert world.take_camera_drops(["cam0", "cam1"]) == [True, True]
    name = world.object_names[-1]
    world.nudge(name, (0.0, 0.01, 0.0))
    assert [(e.kind, e.drawn) for e in events] == [
        (FaultKind.GRIPPER_IGNORE, False), (FaultKind.GRIPPER_IGNORE, False),
        (FaultKind.CAMERA_DROP, False), (FaultKind.CAMERA_DROP, False),
        (FaultKind.NUDGE, False)]
    assert events[1].count == 2 and events[-1].target == name


def test_a_drawn_nudge_moves_the_cube_nearest_the_platform_edge_once(cell):
    world = cell.world
    world.configure_faults(FaultConfig(nudge_per_trial=1.0, nudge_window_s=0.5,
                                       nudge_distance_m=0.02))
    events = record(world)
    world.rerandomize(4)
    due = world.faults.nudge_due_ns
    assert due is not None and 0 <= due - cell.physics.time_ns <= 0.5e9
    middle = 0.5 * np.add(*world.platform_edge())
    target = min((n for n in world.object_names if not world.object_record(n).static),
                 key=lambda n: np.linalg.norm(world.pose(n)[0] - middle))
    before = world.pose(target)[0]
    cell.physics.step(int(np.ceil(0.6 / cell.physics.dt)))
    resting = world.pose(target)[0]
    fired = world.fire_due_nudge()
    moved = world.pose(target)[0] - resting
    assert np.linalg.norm(resting - before) < 1e-3  # the queue cube was at rest
    assert fired.kind is FaultKind.NUDGE and fired.target == target
    assert np.hypot(moved[0], moved[1]) == pytest.approx(0.02, abs=2e-3)
    assert world.fire_due_nudge() is None
    assert len(events) == 1


def test_bad_fault_config_names_the_field():
    with pytest.raises(ValueError, match="nudge_per_trial must be a probability"):
        FaultConfig(nudge_per_trial=1.5)
    with pytest.raises(ValueError, match="slow_driver_delay_s"):
        FaultConfig(slow_driver_delay_s=-1.0)
    with pytest.raises(ValueError, match="gripper_dead_from_command must be an int >= -1"):
        FaultConfig(gripper_dead_from_command=-2)
    with pytest.raises(ValueError, match="gripper_dead_from_command"):
        FaultConfig(gripper_dead_from_command=1.5)


def test_a_dead_gripper_ignores_every_command_from_its_index_across_resets(cell):
    world = cell.world
    world.configure_faults(FaultConfig(gripper_dead_from_command=2))
    events = record(world)
    taken = [world.take_gripper_ignore() for _ in range(2)]
    world.rerandomize(5)  # a new trial: the count goes on
    taken += [world.take_gripper_ignore() for _ in range(3)]
    assert taken == [False, False, True, True, True]
    assert [(e.kind, e.drawn) for e in events] == [(FaultKind.GRIPPER_IGNORE, False)] * 3
    assert events[0].detail == "command 2 ignored (dead from command 2)"

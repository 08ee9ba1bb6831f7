"""Physics: fixed-rate stepping, sim time, step and event hooks, ticks."""

from __future__ import annotations

import pybullet as p
import pytest

from regrasp_cell.sim.physics import Physics


@pytest.fixture
def physics():
    ph = Physics(240, solver_iterations=50, gravity_m_s2=-9.81)
    yield ph
    ph.close()


def test_sim_time_advances_exactly_at_240_hz(physics):
    assert physics.time_ns == 0 and physics.time_s == 0.0
    physics.step(7)
    assert physics.time_ns == 7 * 1_000_000_000 // 240
    physics.step(233)
    assert physics.step_count == 240
    assert physics.time_ns == 1_000_000_000
    assert physics.time_s == 1.0
    physics.step_for(2.5)
    assert physics.time_ns == 3_500_000_000
    params = p.getPhysicsEngineParameters(physicsClientId=physics.client_id)
    assert params["fixedTimeStep"] == pytest.approx(1.0 / 240.0, abs=1e-12)


def test_step_hooks_run_once_per_step_before_physics(physics):
    calls = []

    def a(w):
        calls.append(("a", w.step_count))

    def b(w):
        calls.append(("b", w.step_count))

    ha = physics.add_step_hook(a, "a")
    physics.add_step_hook(b, "b")
    physics.step(3)
    assert calls == [("a", 0), ("b", 0), ("a", 1), ("b", 1), ("a", 2), ("b", 2)]
    physics.remove_step_hook(ha)
    physics.step(1)
    assert calls[-1] == ("b", 3) and len(calls) == 7
    with pytest.raises(ValueError, match="callable"):
        physics.add_step_hook(3)


def test_tick_ends_after_the_step_that_signals_an_event(physics):
    def hook(w):
        if w.step_count == 5:
            w.signal_event()

    physics.add_step_hook(hook, "event at step 5")
    assert physics.tick(12) == 6  # steps 0..5: the event is in step 5's hooks, physics runs
    assert physics.step_count == 6
    assert physics.tick(12) == 12  # no event: a full tick
    physics.signal_event()  # outside a tick: does not shorten the next one
    assert physics.tick(4) == 4
    physics.step(30)  # step() is exact, events or not
    assert physics.step_count == 52
    with pytest.raises(ValueError, match="max_steps"):
        physics.tick(0)


def test_event_hooks_run_once_after_a_tick_that_an_event_ended(physics):
    after = []
    handle = physics.add_event_hook(lambda w: after.append(w.step_count), "after")
    physics.add_step_hook(lambda w: w.step_count in (3, 20, 50) and w.signal_event(), "events")
    physics.tick(10)
    physics.tick(10)  # no event in steps 4..13
    physics.step(30)  # step() runs no event hooks (the event at step 20)
    physics.tick(10)  # the event at step 50
    assert after == [4, 51]
    physics.remove_event_hook(handle)
    physics.step(2)
    physics.add_step_hook(lambda w: w.signal_event(), "always")
    physics.tick(10)
    assert after == [4, 51]
    with pytest.raises(ValueError, match="callable"):
        physics.add_event_hook(None)

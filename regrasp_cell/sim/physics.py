"""The physics of the simulated cell: one pybullet DIRECT client stepped at a fixed rate.

Every pybullet call carries this client's ``physicsClientId`` so several cells can live in one
process without interfering. Controllers (the arm's trajectory tracker, the gripper, the tactile
hand) register step hooks that run before each physics step, so motions are executed
deterministically inside the step loop and sim time advances only through :meth:`Physics.step`.
The world, the arm, the gripper, the cameras and the tactile hand all take one :class:`Physics`;
this module imports nothing else of the simulator, so none of them import each other for it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pybullet as p

from regrasp_cell.sim.errors import SimError

StepHook = Callable[["Physics"], None]
NS_PER_S = 1_000_000_000


class Physics:
    """A pybullet DIRECT client, its fixed step, sim time, step and event hooks, and the rng of
    the trial's noise (reseeded by the world from its hidden parameters)."""

    def __init__(self, time_step_hz: int, *, solver_iterations: int, gravity_m_s2: float) -> None:
        if not (isinstance(time_step_hz, int | np.integer) and time_step_hz > 0):
            raise ValueError(f"time_step_hz must be a positive int, got {time_step_hz!r}")
        self.rate_hz = int(time_step_hz)
        self.solver_iterations = int(solver_iterations)
        self.gravity_m_s2 = float(gravity_m_s2)
        self.client_id: int = p.connect(p.DIRECT)
        if self.client_id < 0:
            raise SimError("pybullet could not open a DIRECT client")
        self.rng = np.random.default_rng(0)
        self._hooks: dict[int, tuple[str, StepHook]] = {}
        self._step_hooks: tuple[StepHook, ...] = ()
        self._event_hooks: dict[int, tuple[str, StepHook]] = {}
        self._event = False
        self._next_hook = 0
        self._steps = 0
        self.restart()

    def restart(self) -> None:
        """Empty the simulation and set its parameters again; sim time restarts at 0 (the
        hooks stay registered)."""
        cid = self.client_id
        p.resetSimulation(physicsClientId=cid)
        p.setPhysicsEngineParameter(
            fixedTimeStep=self.dt,
            numSolverIterations=self.solver_iterations,
            numSubSteps=0,
            deterministicOverlappingPairs=1,
            physicsClientId=cid,
        )
        p.setGravity(0.0, 0.0, self.gravity_m_s2, physicsClientId=cid)
        self._steps = 0

    def reseed(self, noise_seed: int) -> None:
        """A fresh :attr:`rng` from ``noise_seed`` (the trial's actuation noise draws)."""
        self.rng = np.random.default_rng(noise_seed)

    def close(self) -> None:
        if self.client_id >= 0:
            p.disconnect(physicsClientId=self.client_id)
            self.client_id = -1

    # ----------------------------------------------------------------- time
    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def step_count(self) -> int:
        return self._steps

    @property
    def time_ns(self) -> int:
        """Sim time in integer nanoseconds, computed from the step count (no drift)."""
        return self._steps * NS_PER_S // self.rate_hz

    @property
    def time_s(self) -> float:
        return self._steps / self.rate_hz

    # ----------------------------------------------------------------- hooks
    def add_step_hook(self, hook: StepHook, name: str = "") -> int:
        """Register ``hook(physics)``, called before every physics step; returns a handle."""
        handle = self._register(self._hooks, hook, name)
        self._step_hooks = tuple(h for _name, h in self._hooks.values())
        return handle

    def remove_step_hook(self, handle: int) -> None:
        self._hooks.pop(handle, None)
        self._step_hooks = tuple(h for _name, h in self._hooks.values())

    def add_event_hook(self, hook: StepHook, name: str = "") -> int:
        """Register ``hook(physics)``, called after the last step of a tick that an event ended
        (the drivers publish their state right after a command); returns a handle."""
        return self._register(self._event_hooks, hook, name)

    def remove_event_hook(self, handle: int) -> None:
        self._event_hooks.pop(handle, None)

    def _register(self, hooks: dict[int, tuple[str, StepHook]], hook: StepHook,
                  name: str) -> int:
        if not callable(hook):
            raise ValueError(f"hook must be callable, got {hook!r}")
        handle = self._next_hook
        self._next_hook += 1
        hooks[handle] = (name, hook)
        return handle

    # ----------------------------------------------------------------- stepping
    def step(self, n: int = 1) -> int:
        """Advance ``n`` fixed physics steps (hooks first in each); returns the step count."""
        if not isinstance(n, int | np.integer) or n < 0:
            raise ValueError(f"n must be a non-negative int, got {n!r}")
        for _ in range(int(n)):
            self._step_once()
        return self._steps

    def _step_once(self) -> None:
        # the hooks as registered when the step began (a hook may add or remove hooks); the
        # tuple is rebuilt on registration, not copied from the dict every step
        for hook in self._step_hooks:
            hook(self)
        p.stepSimulation(physicsClientId=self.client_id)
        self._steps += 1

    def signal_event(self) -> None:
        """Mark that something a node waits for happened in this step (a move or gripper
        command finished): `tick` ends after it, so the node can answer without waiting out
        the rest of the tick."""
        self._event = True

    def tick(self, max_steps: int) -> int:
        """Advance up to ``max_steps`` steps, ending early after a step with an event (see
        `signal_event`; then the event hooks run); returns the steps taken."""
        if not isinstance(max_steps, int | np.integer) or max_steps < 1:
            raise ValueError(f"max_steps must be a positive int, got {max_steps!r}")
        self._event = False
        start = self._steps
        while self._steps - start < max_steps and not self._event:
            self._step_once()
        if self._event:
            self._event = False
            for _name, hook in list(self._event_hooks.values()):
                hook(self)
        return self._steps - start

    def step_for(self, seconds: float) -> int:
        return self.step(round(seconds * self.rate_hz))

    def run_until(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Step until ``predicate()`` holds (True) or ``timeout_s`` of sim time passed (False)."""
        end = self._steps + math.ceil(timeout_s * self.rate_hz)
        while not predicate():
            if self._steps >= end:
                return False
            self.step()
        return True

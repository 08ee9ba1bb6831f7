"""The haptic explorer's services as the haptic cell's `Explorer` port (paper 003), over ROS:
create_run, ask, tell, best, metric and list_runs of /haptic_explorer."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from regrasp_cell_interfaces.srv import (
    HapticAsk,
    HapticBest,
    HapticCreateRun,
    HapticListRuns,
    HapticMetric,
    HapticTell,
)

from haptic_explore.records import GraspMetric
from haptic_explore.trials import ExplorationRun, Recommendation, Suggestion
from regrasp_cell.campaign import StepFailed, TactileReading
from regrasp_cell.ros.ports import tactile_state

if TYPE_CHECKING:
    from regrasp_cell.ros.runner_node import RunnerNode

EXPLORER = "/haptic_explorer"


def floats(values: Any) -> list[float]:
    """An array (any shape; None: empty) as the flat float list a message field takes."""
    return [] if values is None else [float(v) for v in np.ravel(values)]


class RosExplorer:
    """The haptic_explorer's services; a refused call is a StepFailed with its message."""

    def __init__(self, node: RunnerNode, *, timeout_s: float) -> None:
        self._node = node
        self._timeout_s = timeout_s
        services = ((HapticCreateRun, "create_run"), (HapticAsk, "ask"), (HapticTell, "tell"),
                    (HapticBest, "best"), (HapticMetric, "metric"),
                    (HapticListRuns, "list_runs"))
        self._clients = {srv.Request: node.create_client(srv, f"{EXPLORER}/{name}")
                         for srv, name in services}

    async def _call(self, request: Any, what: str) -> Any:
        answer = await self._node._service_answer(self._clients[type(request)], request, what,
                                                  self._timeout_s)
        if not answer.success:
            raise StepFailed(f"{what}: {answer.message}")
        return answer

    async def run_ids(self, what: str) -> list[str]:
        return [r.run_id for r in (await self._call(HapticListRuns.Request(), what)).runs]

    async def create_run(self, run: ExplorationRun, what: str) -> None:
        await self._call(HapticCreateRun.Request(
            method=run.method, run_id=run.run_id, bounds=floats(run.bounds),
            input_noise_cov=floats(run.input_noise_cov), n_probes=run.n_probes,
            seed=run.seed), what)

    async def ask(self, run_id: str, what: str) -> Suggestion:
        a = await self._call(HapticAsk.Request(run_id=run_id), what)
        return Suggestion(bool(a.done), np.asarray(a.x, dtype=float), int(a.n_observed))

    async def tell(self, run_id: str, x: np.ndarray, metric: float, what: str
                   ) -> Recommendation:
        t = await self._call(HapticTell.Request(run_id=run_id, x=floats(x), metric=metric),
                             what)
        return Recommendation(np.asarray(t.best_x, dtype=float), float(t.best_score),
                              float("nan"), t.best_criterion)

    async def best(self, run_id: str, what: str) -> Recommendation:
        b = await self._call(HapticBest.Request(run_id=run_id), what)
        return Recommendation(np.asarray(b.x, dtype=float), float(b.score), float(b.observed),
                              b.criterion)

    async def metric(self, reading: TactileReading, what: str) -> GraspMetric:
        m = await self._call(HapticMetric.Request(state=tactile_state(reading)), what)
        return GraspMetric(float(m.q_v), int(m.n_contacts), float(m.gws_epsilon),
                           float(m.gws_volume), bool(m.force_closure), m.reason)

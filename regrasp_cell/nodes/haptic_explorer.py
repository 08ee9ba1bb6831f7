"""haptic_explorer: ask/tell haptic exploration runs of paper 003 (section 3.3) over services.

A trial runner creates a run over the 2-D probe box of the object (object frame, m), then loops
ask -> move the hand there, close, read the fingertips -> metric -> tell, and finally lifts at
best. Runs live in a `haptic_explore.explorer.RunStore` folder (`run_store_dir`), written after
every change, so a restarted server continues them with the same suggestions.

Serves:
- `~/create_run` (regrasp_cell_interfaces/srv/HapticCreateRun): method grid | bo | ubo, bounds,
  UBO input noise covariance, probe budget, seed -> run id.
- `~/ask` (regrasp_cell_interfaces/srv/HapticAsk): run id -> next probe x, or done.
- `~/tell` (regrasp_cell_interfaces/srv/HapticTell): run id, x, metric Q_v >= 0 -> accepted,
  observation count, current best.
- `~/best` (regrasp_cell_interfaces/srv/HapticBest): run id -> recommended point, criterion, score.
- `~/list_runs` (regrasp_cell_interfaces/srv/HapticListRuns): the runs and unreadable run files.
- `~/metric` (regrasp_cell_interfaces/srv/HapticMetric): a TactileState -> Q_v (eq. 2) and the
  6-D grasp wrench space (epsilon, volume, force closure); 0 and a reason below 3 contacts.
Publishes and subscribes: nothing. Calls: nothing.
Bad requests (unknown method or run id, a run id longer than 64 characters, probes outside the
bounds, NaN or negative metrics, malformed tactile states, forces too large for a finite Q_v)
are answered with success=false and a message naming the field.
The algorithms are in `haptic_explore` (explorer.py, wrench_space.py); the core pins BLAS pools
to one thread in ask() and best_point().
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from regrasp_cell_interfaces.msg import HapticRunInfo
from regrasp_cell_interfaces.srv import (
    HapticAsk,
    HapticBest,
    HapticCreateRun,
    HapticListRuns,
    HapticMetric,
    HapticTell,
)

from haptic_explore.errors import HapticExploreError, UnknownRunError
from haptic_explore.explorer import Explorer, RunStore, explorer_class
from haptic_explore.wrench_space import (
    active_contacts,
    force_wrench_space_volume,
    grasp_wrench_space,
)
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.services import guarded

MIN_CONTACTS = 3
HULL_VOLUME_BOUND = 8.0
"""Bound on the volume of a hull of vectors of length <= F over F^3 (the sphere's 4/3 pi)."""
MAX_FORCE_N = float(np.cbrt(np.finfo(float).max / HULL_VOLUME_BOUND / 3.0 ** 1.5))
"""Largest force component for which Q_v (N^3) stays a finite float64: the vectors' lengths
are at most sqrt(3) times it."""


@dataclass(frozen=True)
class HapticExplorerConfig:
    run_store_dir: str = param(
        "bags/haptic_runs", "folder of the run store (one JSON file per run); empty: memory only"
    )
    default_n_probes: int = param(50, "probe budget when a create_run request says 0")
    max_n_probes: int = param(1000, "largest probe budget a run may ask for")
    default_input_noise_cov: list[float] = param(
        [1.0e-4, 0.0, 0.0, 1.0e-4],
        "UBO input noise Sigma_x (m^2, 2 x 2 row-major) when a request gives none",
    )
    kappa: float = param(1.0, "UBO sigma point scale kappa (eq. 3)")
    n_initial: int = param(10, "BO/UBO: Latin-hypercube probes before the GP is used")
    xi: float = param(0.02, "BO/UBO: initial EI margin (standardized metric units)")
    grid_shuffle: bool = param(True, "grid: probe the grid points in a seeded random order")
    friction_coefficient: float = param(0.5, "GWS friction coefficient when a request says 0")
    friction_cone_edges: int = param(8, "edges of the linearized friction cones of the GWS")
    min_force_n: float = param(1e-6, "fingertip force (N) above which a fingertip is a contact")

    def __post_init__(self) -> None:
        if self.default_n_probes < 1:
            raise ValueError(
                f"parameter 'default_n_probes' must be >= 1, got {self.default_n_probes}")
        if self.max_n_probes < self.default_n_probes:
            raise ValueError("parameter 'max_n_probes' must be >= default_n_probes")
        cov = np.asarray(self.default_input_noise_cov, dtype=float)
        if cov.shape != (4,) or not np.all(np.isfinite(cov)):
            raise ValueError("parameter 'default_input_noise_cov' must hold 4 finite numbers")
        if not (math.isfinite(self.kappa) and self.kappa > -2):
            raise ValueError(f"parameter 'kappa' must exceed -2, got {self.kappa}")
        if self.n_initial < 1:
            raise ValueError(f"parameter 'n_initial' must be >= 1, got {self.n_initial}")
        if not (math.isfinite(self.xi) and self.xi >= 0):
            raise ValueError(f"parameter 'xi' must be finite and >= 0, got {self.xi}")
        if not (math.isfinite(self.friction_coefficient) and self.friction_coefficient > 0):
            raise ValueError("parameter 'friction_coefficient' must be > 0")
        if self.friction_cone_edges < 3:
            raise ValueError("parameter 'friction_cone_edges' must be >= 3")
        if not (math.isfinite(self.min_force_n) and self.min_force_n >= 0):
            raise ValueError("parameter 'min_force_n' must be finite and >= 0")


def _field_error(field: str, error: Exception) -> ValueError:
    """A ValueError whose message starts with the request field it is about."""
    text = str(error)
    return ValueError(text if text.startswith(field) else f"{field}: {text}")


def _probe(values: Any, field: str) -> np.ndarray:
    x = np.asarray(values, dtype=float)
    if x.shape != (2,):
        raise ValueError(f"{field}: expected 2 coordinates (x, y) in m, got {x.size}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{field}: must be finite, got {x.tolist()}")
    return x


def _vectors(items: Any) -> np.ndarray:
    return np.array([[v.x, v.y, v.z] for v in items], dtype=float).reshape(-1, 3)


class HapticExplorer(CellNode):
    """Serves ask/tell exploration runs kept in a RunStore, and the grasp metric helper."""

    config_type = HapticExplorerConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("haptic_explorer", **node_kwargs)
        self.config = declare_config(self, self.config_type)
        self.store = RunStore(self.config.run_store_dir or None)
        for run_id, why in self.store.load_errors.items():
            self.get_logger().error(f"run {run_id!r} could not be restored: {why}")
        if self.store.run_ids():
            self.get_logger().info(f"restored {len(self.store.run_ids())} runs")
        self.create_service(HapticCreateRun, "~/create_run", guarded(self, self._on_create))
        self.create_service(HapticAsk, "~/ask", guarded(self, self._on_ask))
        self.create_service(HapticTell, "~/tell", guarded(self, self._on_tell))
        self.create_service(HapticBest, "~/best", guarded(self, self._on_best))
        self.create_service(HapticListRuns, "~/list_runs", guarded(self, self._on_list))
        self.create_service(HapticMetric, "~/metric", guarded(self, self._on_metric))

    # ------------------------------------------------------------------ runs
    def _run(self, run_id: str) -> Explorer:
        try:
            return self.store.get(run_id)
        except UnknownRunError as error:
            raise ValueError(f"run_id: unknown run id {run_id!r}") from error

    def _explorer_params(self, method: str, request: HapticCreateRun.Request) -> dict[str, Any]:
        bounds = np.asarray(request.bounds, dtype=float)
        if bounds.shape != (4,):
            raise ValueError(
                f"bounds: expected 4 numbers x_lo, x_hi, y_lo, y_hi (m), got {bounds.size}"
            )
        if not np.all(np.isfinite(bounds)) or bounds[1] <= bounds[0] or bounds[3] <= bounds[2]:
            raise ValueError(f"bounds: expected finite values with low < high, got "
                             f"{bounds.tolist()}")
        n_probes = int(request.n_probes) or self.config.default_n_probes
        if n_probes > self.config.max_n_probes:
            raise ValueError(f"n_probes: at most {self.config.max_n_probes}, got {n_probes}")
        params: dict[str, Any] = {
            "bounds": bounds.reshape(2, 2).tolist(), "n_probes": n_probes,
            "seed": int(request.seed),
        }
        if method == "grid":
            params["shuffle"] = bool(self.config.grid_shuffle)
            return params
        params.update(n_initial=int(self.config.n_initial), xi=float(self.config.xi))
        if method == "ubo":
            cov = np.asarray(request.input_noise_cov or self.config.default_input_noise_cov,
                             dtype=float)
            if cov.shape != (4,) or not np.all(np.isfinite(cov)):
                raise ValueError(f"input_noise_cov: expected 4 finite numbers (2 x 2 "
                                 f"row-major, m^2), got {cov.tolist()}")
            params.update(input_noise_cov=cov.reshape(2, 2).tolist(),
                          kappa=float(self.config.kappa))
        return params

    def _on_create(self, request: HapticCreateRun.Request,
                   response: HapticCreateRun.Response) -> HapticCreateRun.Response:
        method = explorer_class(request.method).method  # ValueError names 'method'
        params = self._explorer_params(method, request)
        try:
            run_id = self.store.create(method, run_id=request.run_id or None, **params)
        except ValueError as error:  # the core's messages start with the parameter's name
            text = str(error).replace("Sigma_x", "input_noise_cov", 1)
            field = text.split(" ", 1)[0]
            raise _field_error(field if field in (*params, "run_id") else "request",
                               ValueError(text)) from error
        response.success = True
        response.run_id = run_id
        response.method = method
        response.n_probes = n_probes = params["n_probes"]
        response.message = f"{method} run {run_id} with {n_probes} probes"
        self.get_logger().info(response.message)
        return response

    def _on_ask(self, request: HapticAsk.Request,
                response: HapticAsk.Response) -> HapticAsk.Response:
        explorer = self._run(request.run_id)
        response.n_probes = int(explorer.n_probes)
        if explorer.done:
            response.done = True
            response.message = "all probes are used: call best"
        else:
            response.x = self.store.ask(request.run_id).tolist()
            response.message = f"probe {explorer.n_observed + 1} of {explorer.n_probes}"
        response.n_observed = explorer.n_observed
        response.success = True
        return response

    def _on_tell(self, request: HapticTell.Request,
                 response: HapticTell.Response) -> HapticTell.Response:
        explorer = self._run(request.run_id)
        x = _probe(request.x, "x")
        metric = float(request.metric)
        if not (math.isfinite(metric) and metric >= 0.0):
            raise ValueError(f"metric: must be finite and >= 0, got {metric}")
        if explorer.done:
            raise ValueError(f"run_id: all {explorer.n_probes} probes of run "
                             f"{request.run_id!r} are used")
        try:
            self.store.tell(request.run_id, x, metric)
        except ValueError as error:
            raise _field_error("x", error) from error
        best = explorer.best_point()
        response.success = response.accepted = True
        response.n_observed = explorer.n_observed
        response.n_probes = int(explorer.n_probes)
        response.done = explorer.done
        response.best_x = best.x.tolist()
        response.best_score = best.score
        response.best_criterion = best.criterion
        response.message = f"{explorer.n_observed} of {explorer.n_probes} probes observed"
        return response

    def _on_best(self, request: HapticBest.Request,
                 response: HapticBest.Response) -> HapticBest.Response:
        explorer = self._run(request.run_id)
        try:
            best = explorer.best_point()
        except HapticExploreError as error:
            raise ValueError(f"run_id: {error}") from error
        response.success = True
        response.x = best.x.tolist()
        response.score = best.score
        response.observed = best.observed
        response.index = best.index
        response.criterion = best.criterion
        response.n_observed = explorer.n_observed
        response.message = f"best of {explorer.n_observed} observations by {best.criterion}"
        return response

    def _on_list(self, request: HapticListRuns.Request,
                 response: HapticListRuns.Response) -> HapticListRuns.Response:
        for run_id in self.store.run_ids():
            explorer = self.store.get(run_id)
            response.runs.append(HapticRunInfo(
                run_id=run_id, method=explorer.method,
                bounds=np.asarray(explorer.bounds_, dtype=float).ravel().tolist(),
                n_probes=int(explorer.n_probes), n_observed=explorer.n_observed,
                done=explorer.done, has_pending=explorer.pending_ is not None,
            ))
        response.load_errors = [f"{k}: {v}" for k, v in sorted(self.store.load_errors.items())]
        response.success = True
        response.message = f"{len(response.runs)} runs"
        return response

    # ------------------------------------------------------------------ metric
    def _on_metric(self, request: HapticMetric.Request,
                   response: HapticMetric.Response) -> HapticMetric.Response:
        state = request.state
        n_fingers = len(state.fingers)
        forces = _vectors(state.forces)
        if forces.shape[0] != n_fingers:
            raise ValueError(f"state.forces: {forces.shape[0]} forces for {n_fingers} fingers")
        if not np.all(np.isfinite(forces)):
            raise ValueError("state.forces: must be finite")
        if len(forces) and np.abs(forces).max() > MAX_FORCE_N:
            raise ValueError(f"state.forces: at most {MAX_FORCE_N:.3g} N per component, got "
                             f"{float(np.abs(forces).max()):.3g} N")
        points = _vectors(state.contact_points)
        normals = _vectors(state.contact_normals)
        finger = np.asarray(state.contact_finger, dtype=int)
        if not (len(points) == len(normals) == len(finger)):
            raise ValueError(
                f"state.contact_points, contact_normals, contact_finger: lengths {len(points)}, "
                f"{len(normals)}, {len(finger)} differ")
        if np.any(finger >= n_fingers):
            raise ValueError(f"state.contact_finger: index >= {n_fingers} fingers")
        if not (np.all(np.isfinite(points)) and np.all(np.isfinite(normals))):
            raise ValueError("state.contact_points/contact_normals: must be finite")
        if len(normals) and np.any(np.linalg.norm(normals, axis=1) == 0):
            raise ValueError("state.contact_normals: must be non-zero")
        mu = float(request.mu) or self.config.friction_coefficient
        if not (math.isfinite(mu) and mu > 0):
            raise ValueError(f"mu: must be finite and > 0 (0: the default), got {request.mu}")

        active = (active_contacts(forces, min_force_n=self.config.min_force_n) if n_fingers
                  else np.zeros(0, dtype=bool))
        n_contacts = int(active.sum())
        response.n_contacts = n_contacts
        response.success = True
        if n_contacts < MIN_CONTACTS:
            response.reason = f"fewer than {MIN_CONTACTS} fingertip contacts ({n_contacts})"
            response.message = f"Q_v 0: {response.reason}"
            return response
        q_v = force_wrench_space_volume(forces, min_force_n=self.config.min_force_n)
        reasons = [] if q_v > 0 else ["fingertip forces and the origin lie in one plane"]
        used = active[finger] if len(finger) else np.zeros(0, dtype=bool)  # fingertips in contact
        response.n_contact_points = int(used.sum())
        if not used.any():
            reasons.append("no contact points of the fingertips in contact: no GWS")
        else:
            gws = grasp_wrench_space(points[used], normals[used], mu=mu,
                                     n_edges=self.config.friction_cone_edges)
            if not all(map(math.isfinite, (gws.epsilon, gws.volume, gws.torque_scale))):
                raise ValueError("state.contact_points: too far from the object frame's origin "
                                 "for a finite grasp wrench space")
            response.gws_epsilon = gws.epsilon
            response.gws_volume = gws.volume
            response.force_closure = gws.force_closure
            response.torque_scale_m = gws.torque_scale
            if not gws.force_closure:
                reasons.append("no force closure")
        response.q_v = q_v
        response.reason = "; ".join(reasons)
        response.message = f"Q_v {q_v:.6g} N^3 from {n_contacts} contacts"
        return response


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: HapticExplorer(), args)

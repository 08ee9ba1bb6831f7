"""regrasp_model_server: fits the regrasp models (paper 000) from bags and answers queries.

Serves `~/predict` (regrasp_cell_interfaces/srv/PredictRegrasp: batches of (s, a) of either
condition -> p_grasped, and only when asked the mean, mode, a density grid and samples of that
condition's s'), `~/fit` (regrasp_cell_interfaces/srv/FitRegrasp: campaigns under `bag_root` ->
bandwidths, CV scores, counts, the hold-out log-loss, what was saved where; evaluate_only fits
without saving or serving) and `~/status` (std_srvs/srv/Trigger: the serving model's summary as
JSON). A fit runs in a worker thread: queries keep being answered by the previous model, and a
failed fit keeps it. The fit service reads only campaign folders directly under `bag_root`.
With `ray_address` set the fit's CV sums run on Ray there (regrasp.rowblocks; same
answers), and the fit's answer says where it ran.
A predict's cost is bounded before it is computed (rows, and rows jointly with grid cells and
samples); any but a small one is computed in a worker thread too, while further predicts are
answered.

A model whose condition had too few trials (regrasp.sufficiency) is not fitted: the fit still
succeeds when a classifier could be fitted, and its message, `~/status` ("not_fitted") and
every predict of that condition (success=false) say why, with the counts and the minimum.
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from regrasp_cell_interfaces.srv import FitRegrasp, PredictRegrasp
from sklearn.metrics import log_loss
from std_srvs.srv import Trigger

from regrasp_cell.bagio import campaign_folder, skipped_note
from regrasp_cell.regrasp.dataset import IN_HAND, PLATFORM, RegraspDataset, read_campaigns
from regrasp_cell.regrasp.errors import FitError, NotFittedError, RegraspModelError
from regrasp_cell.regrasp.evaluation import holdout_split
from regrasp_cell.regrasp.kernels import RHO_MM
from regrasp_cell.regrasp.models import RegraspModels, classifier_options
from regrasp_cell.regrasp.rowblocks import IN_PROCESS, check_ray_address, fit_on
from regrasp_cell.ros.futures import in_worker, wait_until
from regrasp_cell.ros.main import run_node
from regrasp_cell.ros.node import CellNode
from regrasp_cell.ros.params import declare_config, param
from regrasp_cell.ros.services import guarded_async, triplet_rows


@dataclass(frozen=True)
class ModelServerConfig:
    bag_root: str = param("bags", "folder whose campaign sub-folders the fit service may read")
    model_path: str = param("bags/models/regrasp", "folder the fitted model is saved in")
    load_at_start: bool = param(True, "load the saved model at start when it exists")
    rho_mm: float = param(RHO_MM, "radius of gyration of the cube (mm), the kernels' rho")
    max_batch: int = param(100_000, "largest query batch", runtime=True)
    max_grid_size: int = param(64, "largest density grid per axis", runtime=True)
    max_samples: int = param(10_000, "largest number of s' samples per query", runtime=True)
    max_grid_cells: int = param(
        2_097_152, "most density-grid cells one predict answers: rows x grid_size^3 (8 bytes "
        "each in the answer; 0.1 s per 64^3 grid on the bench model)", runtime=True)
    max_sample_draws: int = param(
        1_000_000, "most samples of s' one predict answers: rows x n_samples", runtime=True)
    inline_rows: int = param(
        8, "a predict of at most this many rows, without grid or samples, is answered in its "
        "callback; any other is computed in a worker thread while the executor answers others",
        runtime=True)
    rows_per_step: int = param(
        256, "rows of a predict computed at once (bounds its memory: rows x trials x 8 bytes)",
        runtime=True)
    grid_half_width_mm: float = param(30.0, "density grid: x and y span +- this around 0 (mm)")
    seed: int = param(0, "seed of fitting and sampling")
    hand_criterion: str = param(
        "posterior", "in-hand classifier's bandwidth criterion: likelihood (III.B) or posterior"
        " (leave-one-out log-loss of P(grasped | s, a); calibrated, docs/regrasp_evidence.md)")
    platform_criterion: str = param(
        "posterior", "platform classifier's bandwidth criterion: likelihood (III.B) or posterior")
    hand_per_coordinate: bool = param(
        True, "in-hand classifier: one bandwidth per coordinate (false: III.B's h1, h2)")
    platform_per_coordinate: bool = param(
        True, "platform classifier: one bandwidth per coordinate (false: III.B's h1, h2)")
    per_coordinate_min_class_trials: int = param(
        100, "a condition whose smaller class has fewer training trials gets one bandwidth per "
        "coordinate only where 5-fold cross-validation prefers it to h1, h2")
    ray_address: str = param(
        IN_PROCESS, "where a fit's cross-validation sums run: '' in this process, 'local' a Ray "
        "started for the fit, or a Ray cluster (auto, HOST:PORT, ray://HOST:PORT; the sharded "
        "campaigns' --ray-address); the fitted bandwidths are the same")

    def __post_init__(self) -> None:
        for name in ("rho_mm", "max_batch", "grid_half_width_mm", "max_grid_cells",
                     "max_sample_draws", "inline_rows", "rows_per_step"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        RegraspModels(**classifier_options(self))  # its own checks, naming the bad option
        check_ray_address(self.ray_address)


def s_next_fields(request: PredictRegrasp.Request) -> list[str]:
    """The request's fields that ask for something of s' (each needs a model of s')."""
    return [name for name, asked in (
        ("with_mean", request.with_mean), ("with_mode", request.with_mode),
        ("grid_size", request.grid_size > 0), ("n_samples", request.n_samples > 0)) if asked]


def holdout_log_loss(models: RegraspModels, test: RegraspDataset | None) -> float:
    """Log-loss of the in-hand P(grasped | s, a) on held-out trials; NaN without any (or
    without an in-hand classifier)."""
    if test is None or models.in_hand is None:
        return math.nan
    rows = test.subset(test.condition_rows(IN_HAND))
    if not len(rows):
        return math.nan
    p = models.p_grasped(IN_HAND, rows.s, rows.a)
    return float(log_loss(rows.grasped, p, labels=[False, True]))


class RegraspModelServer(CellNode):
    """Serves the regrasp models; fits from recorded campaigns without blocking queries."""

    config_type = ModelServerConfig

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("regrasp_model_server", **node_kwargs)
        self.config = declare_config(self, self.config_type)
        self.models: RegraspModels | None = None
        self._fit_lock = threading.Lock()
        self._rng = np.random.default_rng(self.config.seed)
        path = Path(self.config.model_path)
        if self.config.load_at_start and (path / "bundle.json").exists():
            try:
                self.models = RegraspModels.load(path)
                self.get_logger().info(f"loaded the regrasp model from {path}")
            except (RegraspModelError, OSError, KeyError, ValueError) as error:
                self.get_logger().error(f"cannot load {path}: {error}")
        # reentrant: while a large predict is computed in a worker thread, the executor takes
        # and answers further predicts
        predict_group = ReentrantCallbackGroup()
        self._wake = self.create_guard_condition(lambda: None, callback_group=predict_group)
        self.create_service(
            PredictRegrasp, "~/predict", guarded_async(self, self._on_predict),
            callback_group=predict_group,
        )
        # its own callback group, so that queries are served while a fit runs
        self.create_service(
            FitRegrasp, "~/fit", guarded_async(self, self._on_fit),
            callback_group=MutuallyExclusiveCallbackGroup(),
        )
        self.create_service(Trigger, "~/status", self._on_status)

    def apply_runtime_config(self, old: ModelServerConfig, new: ModelServerConfig) -> None:
        """`ros2 param set` of a request limit: the next predict is checked and split by it (a
        predict already running keeps the limits it started with)."""

    def _check_predict(self, models: RegraspModels | None,
                       request: PredictRegrasp.Request) -> tuple[np.ndarray, np.ndarray]:
        """The request's states and actions; ValueError naming the field or the limit (the
        cost of a query is bounded before any of it is computed)."""
        if models is None:
            raise ValueError("no model is loaded: call ~/fit first")
        if request.condition not in (IN_HAND, PLATFORM):
            raise ValueError(
                f"condition: expected 0 (in hand) or 1 (platform), got {request.condition}"
            )
        s = triplet_rows(request.states, "states", "max_batch", self.config.max_batch)
        a = triplet_rows(request.actions, "actions", "max_batch", self.config.max_batch)
        if len(s) != len(a):
            raise ValueError(f"states and actions: {len(s)} and {len(a)} rows differ")
        if np.any(np.abs(s[:, 2]) > math.pi / 4 + 1e-9):
            raise ValueError("states: theta must lie in [-pi/4, pi/4] (the cube's symmetry)")
        if request.grid_size > self.config.max_grid_size:
            raise ValueError(f"grid_size: at most {self.config.max_grid_size}")
        if request.n_samples > self.config.max_samples:
            raise ValueError(f"n_samples: at most {self.config.max_samples}")
        cells = len(s) * int(request.grid_size) ** 3
        if cells > self.config.max_grid_cells:
            raise ValueError(
                f"grid_size: {len(s)} rows x {request.grid_size}^3 = {cells} grid cells exceed "
                f"max_grid_cells {self.config.max_grid_cells}")
        draws = len(s) * int(request.n_samples)
        if draws > self.config.max_sample_draws:
            raise ValueError(
                f"n_samples: {len(s)} rows x {request.n_samples} = {draws} samples exceed "
                f"max_sample_draws {self.config.max_sample_draws}")
        asked = s_next_fields(request)
        if asked:
            try:
                models.conditional_for(request.condition)
            except NotFittedError as error:
                raise ValueError(f"{', '.join(asked)}: {error}") from None
        return s, a

    async def _on_predict(
        self, request: PredictRegrasp.Request, response: PredictRegrasp.Response
    ) -> PredictRegrasp.Response:
        models = self.models  # one reference for the whole query, even if a fit swaps it
        s, a = self._check_predict(models, request)
        answer: dict[str, np.ndarray] = {}
        if len(s) <= self.config.inline_rows and not (request.grid_size or request.n_samples):
            self._compute(models, request, s, a, answer)
        else:
            await in_worker(lambda: self._compute(models, request, s, a, answer), self._wake)
        response.p_grasped = answer["p_grasped"].tolist()
        if request.with_mean:
            response.s_next_mean = answer["mean"].ravel().tolist()
        if request.with_mode:
            response.s_next_mode = answer["mode"].ravel().tolist()
        if request.grid_size:
            response.grid_x_mm, response.grid_y_mm, response.grid_theta_rad = (
                ax.tolist() for ax in self._grid_axes(int(request.grid_size))
            )
            response.grid_density = answer["grid"].ravel().tolist()
        if request.n_samples:
            response.samples = answer["samples"].ravel().tolist()
        response.success = True
        response.message = f"{len(s)} queries: " + ", ".join(("p_grasped", *s_next_fields(request)))
        return response

    def _grid_axes(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        half = self.config.grid_half_width_mm
        return (np.linspace(-half, half, n), np.linspace(-half, half, n),
                np.linspace(-math.pi / 4, math.pi / 4, n))

    def _compute(self, models: RegraspModels, request: PredictRegrasp.Request,
                 s: np.ndarray, a: np.ndarray, answer: dict[str, np.ndarray]) -> None:
        """Fill `answer` with what a checked predict asks for, rows in blocks of
        `rows_per_step` (the mixture weights of a block take rows x trials x 8 bytes)."""
        condition = request.condition
        n_rows, step = len(s), self.config.rows_per_step
        parts = {"p_grasped": lambda s_, a_: models.p_grasped(condition, s_, a_)}
        if request.with_mean:
            parts["mean"] = lambda s_, a_: models.s_next_mean(s_, a_, condition)
        if request.with_mode:
            parts["mode"] = lambda s_, a_: models.s_next_mode(s_, a_, condition)
        for name in parts:
            answer[name] = np.empty(n_rows) if name == "p_grasped" else np.empty((n_rows, 3))
        for start in range(0, n_rows, step):
            rows = slice(start, start + step)
            for name, compute in parts.items():
                try:
                    answer[name][rows] = compute(s[rows], a[rows])
                except NotFittedError as error:
                    raise ValueError(str(error)) from error
        if not (request.grid_size or request.n_samples):
            return
        conditional = models.conditional_for(condition)
        if request.grid_size:
            axes = self._grid_axes(int(request.grid_size))
            answer["grid"] = np.stack([conditional.pdf_grid(s[i : i + 1], a[i : i + 1], axes)
                                       for i in range(n_rows)])
        if request.n_samples:
            answer["samples"] = np.stack([conditional.fold(conditional.sample(
                s[i : i + 1], a[i : i + 1], int(request.n_samples), self._rng))
                for i in range(n_rows)])

    async def _on_fit(
        self, request: FitRegrasp.Request, response: FitRegrasp.Response
    ) -> FitRegrasp.Response:
        if not request.campaigns:
            raise ValueError("campaigns: name at least one campaign under the bag root")
        folders = []
        for name in request.campaigns:
            try:
                folder = campaign_folder(self.config.bag_root, name)
            except ValueError as error:
                raise ValueError(f"campaigns: {error}") from None
            if not folder.is_dir():
                raise ValueError(f"campaigns: {name!r} is not a campaign folder under "
                                 f"{folder.parent}")
            folders.append(folder)
        if not 0.0 <= request.holdout_fraction < 1.0:
            raise ValueError("holdout_fraction: expected a value in [0, 1)")
        if not self._fit_lock.acquire(blocking=False):
            raise ValueError("a fit is already running")
        done = threading.Event()
        outcome: dict[str, Any] = {}

        def work() -> None:
            try:
                data, skipped = read_campaigns(folders)
                test = None
                if request.holdout_fraction > 0 and len(data) > 1:
                    train, held_out = holdout_split(
                        len(data), test_fraction=request.holdout_fraction,
                        rng=np.random.default_rng(request.seed),
                    )
                    data, test = data.subset(train), data.subset(held_out)
                with fit_on(self.config.ray_address) as executor:
                    models = RegraspModels(
                        rho_mm=self.config.rho_mm, seed=self.config.seed,
                        **classifier_options(self.config)).fit(data)
                outcome["ran"] = executor.record.describe()
                outcome["holdout_log_loss"] = holdout_log_loss(models, test)
                if not request.evaluate_only:
                    folder = models.save(self.config.model_path)
                    outcome["saved"] = sorted(str(f) for f in folder.iterdir())
                outcome["models"], outcome["skipped"] = models, skipped
            except (FitError, ValueError, RegraspModelError, OSError) as error:
                outcome["error"] = error
            finally:
                done.set()

        # The fit runs in a worker thread while this callback yields to the executor, which keeps
        # answering queries with the previous model (swapped only when the fit succeeded).
        threading.Thread(target=work, daemon=True).start()
        try:
            await wait_until(done.is_set)
        finally:
            self._fit_lock.release()
        if "error" in outcome:
            response.success = False
            response.message = f"fit failed, previous model kept: {outcome['error']}"
            return response
        models = outcome["models"]
        saved = outcome.get("saved", [])
        if not request.evaluate_only:
            self.models = models
        summary = models.summary
        response.success = True
        kinds = {True: "one bandwidth per coordinate", False: "h1, h2", None: "not fitted"}
        response.message = (
            f"fitted on {summary.trials_used} trials; in-hand classifier: "
            f"{kinds[None if models.in_hand is None else models.in_hand.per_coordinate]}, "
            "platform classifier: "
            f"{kinds[None if models.platform is None else models.platform.per_coordinate]}"
        ) + "".join(f"; {reason}" for reason in models.not_fitted.values()) + (
            skipped_note(outcome["skipped"])) + (
            "; evaluate only: nothing saved, the served model is unchanged"
            if request.evaluate_only else
            f"; saved {', '.join(models.fitted())} to {self.config.model_path} "
            f"({len(saved)} files) and serving it") + f"; the fit ran {outcome['ran']}"
        self.get_logger().info(f"fit ran {outcome['ran']}")
        for note in outcome["skipped"]:
            self.get_logger().warning(f"fit skipped {note}")
        response.trials_used = summary.trials_used
        response.n_grasped = summary.n_grasped
        response.n_dropped = summary.n_dropped
        response.n_platform = summary.n_platform
        response.classifier_bandwidths_mm = summary.classifier_bandwidths_mm
        response.conditional_bandwidths_mm = summary.conditional_bandwidths_mm
        response.cv_scores = summary.cv_scores
        response.holdout_log_loss = outcome["holdout_log_loss"]
        response.model_path = "" if request.evaluate_only else str(Path(self.config.model_path))
        response.saved_files = saved
        return response

    def _on_status(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        models = self.models
        response.success = models is not None
        response.message = json.dumps(
            {"loaded": False} if models is None
            else {"loaded": True, "fitted": models.fitted(),
                  "not_fitted": list(models.not_fitted.values()), **models.summary.__dict__}
        )
        return response


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: RegraspModelServer(), args)

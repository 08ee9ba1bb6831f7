"""Ask/tell haptic explorers over a 2-D box (paper 003, section 3.3): uniform grid, Bayesian
optimisation (BO) and unscented Bayesian optimisation (UBO).

Each run has a probe budget (50 in the paper). ``ask()`` suggests the next probe (the same one
until it is told), ``tell(x, metric)`` records an observation, ``best_point()`` reports the grasp
to lift:

- ``UniformGrid``: the best observation.
- ``BayesOpt``: the evaluated point with the highest GP posterior mean (less fooled by a noisy
  lucky reading than the raw best observation; equal to it for noise-free data).
- ``UnscentedBayesOpt``: the evaluated point with the highest unscented expected outcome, the
  posterior mean averaged over its sigma points (Nogueira et al. 2016), so a point on a narrow
  peak loses to one on a broad plateau when the input noise is comparable to the peak's width.

BO/UBO start with a Latin-hypercube design of ``n_initial`` points, then maximize EI (resp.
unscented EI, eq. 3) over a randomly shifted scrambled-Sobol candidate set plus a small cloud
around the incumbent, and polish the best ``n_polish`` candidates with L-BFGS-B using the
analytic acquisition gradient. EI's margin ``xi`` (standardized units) decays linearly from
``xi`` after the initial design to 0 at the last probe: explore first, refine at the end of the
known budget. GP hyperparameters are refitted every step, warm-started from the previous step's
plus ``n_restarts`` screened random restarts; ``best_point()`` fits without moving that warm
start, so asking for the best never changes later suggestions. ``ask()``/``best_point()``
run with BLAS pools pinned to one thread. While every observed metric is equal (e.g. all 0, no
grasp yet) the GP is uninformative and the explorer continues a space-filling Sobol sequence
instead.

A run's whole state is JSON (``to_dict`` / ``from_dict``, ``save`` / ``load``), and ``RunStore``
keeps runs by id on disk so a server restart loses nothing; a restored run makes exactly the
suggestions the uninterrupted one would have.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from scipy.optimize import minimize
from scipy.stats import qmc
from threadpoolctl import ThreadpoolController

from .acquisition import Acquisition, sigma_offsets
from .errors import BudgetExhaustedError, HapticExploreError, UnknownRunError
from .gp import GaussianProcess

STATE_VERSION = 1


class _PolishBudgetError(Exception):
    """Stops an L-BFGS-B polish after its evaluation budget (scipy's maxfun is checked only
    between iterations, so line searches overrun it)."""

_controller: ThreadpoolController | None = None


def _one_thread() -> Any:
    """BLAS pools limited to one thread: GP algebra at n = 50 is ~10x slower multi-threaded on
    a loaded 2-core machine (measured); the controller is built once (14 us per use, not 1 ms)."""
    global _controller
    if _controller is None:
        _controller = ThreadpoolController()
    return _controller.limit(limits=1)


@dataclass(frozen=True)
class BestPoint:
    """The grasp an explorer recommends.

    ``x``: the evaluated probe; ``score``: the value it was chosen by (observation, posterior
    mean or unscented expected outcome, named by ``criterion``); ``observed``: its measured
    metric; ``index``: its position in the observation list.
    """

    x: np.ndarray
    score: float
    observed: float
    index: int
    criterion: str

    def to_dict(self) -> dict[str, Any]:
        return {"x": self.x.tolist(), "score": self.score, "observed": self.observed,
                "index": self.index, "criterion": self.criterion}


def _check_bounds(bounds: Any) -> np.ndarray:
    b = np.asarray(bounds, dtype=float)
    if b.ndim != 2 or b.shape[1] != 2 or b.shape[0] < 1:
        raise ValueError(f"bounds must be a (d, 2) array of [low, high], got {bounds!r}")
    if not np.all(np.isfinite(b)) or np.any(b[:, 1] <= b[:, 0]):
        raise ValueError(f"bounds must be finite with low < high, got {b.tolist()}")
    return b


class Explorer:
    """Common ask/tell bookkeeping, validation and JSON state of the explorers."""

    method: ClassVar[str] = ""
    _param_names: ClassVar[tuple[str, ...]] = ("bounds", "n_probes", "seed")

    def __init__(self, *, bounds: Any, n_probes: int = 50, seed: int = 0) -> None:
        self.bounds = bounds
        self.n_probes = n_probes
        self.seed = seed

    # -------------------------------------------------------------- setup and checks
    def _ensure_setup(self) -> None:
        if getattr(self, "_ready", False):
            return
        self.bounds_ = _check_bounds(self.bounds)
        if not (isinstance(self.n_probes, int | np.integer) and self.n_probes >= 1):
            raise ValueError(f"n_probes must be a positive integer, got {self.n_probes!r}")
        if not isinstance(self.seed, int | np.integer):
            raise ValueError(f"seed must be an integer, got {self.seed!r}")
        self.X_ = np.empty((0, self.bounds_.shape[0]))
        self.y_ = np.empty(0)
        self.pending_: np.ndarray | None = None
        self._validate_params()
        self._ready = True

    def _validate_params(self) -> None:
        """Subclass parameter checks and precomputation (called once)."""

    @property
    def n_observed(self) -> int:
        self._ensure_setup()
        return int(self.y_.shape[0])

    @property
    def done(self) -> bool:
        return self.n_observed >= self.n_probes

    def _check_probe(self, x: Any) -> np.ndarray:
        d = self.bounds_.shape[0]
        try:
            x = np.asarray(x, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ValueError(f"x must be {d} numbers, got {x!r}") from None
        if x.shape != (d,):
            raise ValueError(f"x must have {d} coordinates, got {x.shape[0]}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"x must be finite, got {x.tolist()}")
        lo, hi = self.bounds_[:, 0], self.bounds_[:, 1]
        tol = 1e-9 * (hi - lo)
        if np.any(x < lo - tol) or np.any(x > hi + tol):
            raise ValueError(f"x {x.tolist()} is outside the bounds {self.bounds_.tolist()}")
        return np.clip(x, lo, hi)

    # -------------------------------------------------------------- ask / tell / best
    def ask(self) -> np.ndarray:
        """The next probe (d,); repeated calls return the same probe until it is told."""
        self._ensure_setup()
        if self.done:
            raise BudgetExhaustedError(
                f"all {self.n_probes} probes of this {self.method} run are used")
        if self.pending_ is None:
            with _one_thread():
                x = self._propose()
            self.pending_ = np.clip(x, self.bounds_[:, 0], self.bounds_[:, 1])
        return self.pending_.copy()

    def tell(self, x: Any, metric: float) -> None:
        """Record the metric observed at probe ``x``; the metric must be finite and >= 0."""
        self._ensure_setup()
        if self.done:
            raise BudgetExhaustedError(
                f"all {self.n_probes} probes of this {self.method} run are used")
        x = self._check_probe(x)
        try:
            m = float(metric)
        except (TypeError, ValueError):
            raise ValueError(f"metric must be a number, got {metric!r}") from None
        if not math.isfinite(m) or m < 0.0:
            raise ValueError(f"metric must be finite and non-negative, got {metric!r}")
        self.X_ = np.vstack([self.X_, x[None, :]])
        self.y_ = np.append(self.y_, m)
        self.pending_ = None

    def best_point(self) -> BestPoint:
        """The recommended grasp among the evaluated probes (see the module docstring)."""
        self._ensure_setup()
        if self.n_observed == 0:
            raise HapticExploreError("no observation yet: tell() at least one probe first")
        i = int(np.argmax(self.y_))
        return BestPoint(self.X_[i].copy(), float(self.y_[i]), float(self.y_[i]), i,
                         "best observation")

    def _propose(self) -> np.ndarray:
        raise NotImplementedError

    # -------------------------------------------------------------- state
    def get_params(self) -> dict[str, Any]:
        out = {}
        for k in self._param_names:
            v = getattr(self, k)
            if isinstance(v, np.ndarray | list | tuple):
                v = np.asarray(v, dtype=float).tolist()
            elif isinstance(v, np.generic):
                v = v.item()
            out[k] = v
        return out

    def _extra_state(self) -> dict[str, Any]:
        return {}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        """Subclass hook for restoring ``_extra_state``."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready state: parameters, observations, pending probe, warm-start state."""
        self._ensure_setup()
        return {
            "version": STATE_VERSION,
            "method": self.method,
            "params": self.get_params(),
            "X": self.X_.tolist(),
            "y": self.y_.tolist(),
            "pending": None if self.pending_ is None else self.pending_.tolist(),
            **self._extra_state(),
        }

    @classmethod
    def from_dict(cls, state: dict[str, Any]) -> Explorer:
        """Rebuild an explorer (of the class named in ``state['method']``) from ``to_dict``."""
        if not isinstance(state, dict) or "method" not in state or "params" not in state:
            raise ValueError("state must be a dict with 'method' and 'params'")
        if state.get("version") != STATE_VERSION:
            raise ValueError(f"state version must be {STATE_VERSION}, got {state.get('version')}")
        klass = explorer_class(state["method"])
        ex = klass(**state["params"])
        ex._ensure_setup()
        d = ex.bounds_.shape[0]
        X = np.asarray(state["X"], dtype=float).reshape(-1, d)
        y = np.asarray(state["y"], dtype=float)
        if y.shape != (X.shape[0],):
            raise ValueError(f"state X and y disagree: {X.shape[0]} probes, {y.shape} metrics")
        ex.X_, ex.y_ = X, y
        ex.pending_ = None if state["pending"] is None else ex._check_probe(state["pending"])
        ex._load_extra_state(state)
        return ex

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the state as JSON atomically (temporary file + rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(self.to_dict(), f)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    @staticmethod
    def load(path: str | os.PathLike[str]) -> Explorer:
        with open(path) as f:
            return Explorer.from_dict(json.load(f))


class UniformGrid(Explorer):
    """Uniform grid search: ``n_probes`` cell-centred grid points covering the box, the grid
    shape (nx, ny) with nx * ny = n_probes closest to the box's aspect ratio, probed in a seeded
    random order (``shuffle``) so that every point is equally likely to come early."""

    method = "grid"
    _param_names = ("bounds", "n_probes", "shuffle", "seed")

    def __init__(self, *, bounds: Any, n_probes: int = 50, shuffle: bool = True,
                 seed: int = 0) -> None:
        super().__init__(bounds=bounds, n_probes=n_probes, seed=seed)
        self.shuffle = shuffle

    def _validate_params(self) -> None:
        b = self.bounds_
        if b.shape[0] != 2:
            raise ValueError(f"UniformGrid needs a 2-D box, got {b.shape[0]} dimensions")
        n = int(self.n_probes)
        w = b[:, 1] - b[:, 0]
        shapes = [(nx, n // nx) for nx in range(1, n + 1) if n % nx == 0]
        nx, ny = min(shapes, key=lambda s: abs(math.log(s[0] / s[1]) - math.log(w[0] / w[1])))
        gx = b[0, 0] + (np.arange(nx) + 0.5) * w[0] / nx
        gy = b[1, 0] + (np.arange(ny) + 0.5) * w[1] / ny
        grid = np.array([[x, y] for x in gx for y in gy])
        if self.shuffle:
            grid = grid[np.random.default_rng(self.seed).permutation(n)]
        self.grid_ = grid
        self.grid_shape_ = (nx, ny)

    def _propose(self) -> np.ndarray:
        return self.grid_[self.n_observed].copy()


class BayesOpt(Explorer):
    """Standard BO: GP (Matern 5/2 ARD, marginal-likelihood hyperparameters) + expected
    improvement. ``best_point()`` is the evaluated point with the highest posterior mean.

    ``bounds``: (2, 2) box [[x_lo, x_hi], [y_lo, y_hi]] (any unit, m in the cell);
    ``n_probes``: budget; ``n_initial``: Latin-hypercube probes before the GP is used;
    ``xi``: initial EI margin in standardized metric units (decays to 0, see the module);
    ``n_candidates``: global candidates per step; ``n_polish``: L-BFGS-B polishes;
    ``n_restarts``: random hyperparameter restarts per step; ``seed``: all randomness."""

    method = "bo"
    polish_evals: ClassVar[int] = 12  # acquisition evaluations per L-BFGS-B polish
    n_local: ClassVar[int] = 128  # candidates around the incumbent ...
    local_scale: ClassVar[float] = 0.02  # ... with this std, in box widths
    _param_names = ("bounds", "n_probes", "n_initial", "xi", "n_candidates", "n_polish",
                    "n_restarts", "seed")

    def __init__(self, *, bounds: Any, n_probes: int = 50, n_initial: int = 10,
                 xi: float = 0.02, n_candidates: int = 1024, n_polish: int = 2,
                 n_restarts: int = 1, seed: int = 0) -> None:
        super().__init__(bounds=bounds, n_probes=n_probes, seed=seed)
        self.n_initial = n_initial
        self.xi = xi
        self.n_candidates = n_candidates
        self.n_polish = n_polish
        self.n_restarts = n_restarts

    def _validate_params(self) -> None:
        d = self.bounds_.shape[0]
        for name in ("n_initial", "n_candidates"):
            v = getattr(self, name)
            if not (isinstance(v, int | np.integer) and v >= 1):
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        for name in ("n_polish", "n_restarts"):
            v = getattr(self, name)
            if not (isinstance(v, int | np.integer) and v >= 0):
                raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
        if not (math.isfinite(self.xi) and self.xi >= 0):
            raise ValueError(f"xi must be finite and >= 0, got {self.xi!r}")
        self.initial_design_ = qmc.scale(
            qmc.LatinHypercube(d=d, seed=self.seed).random(self.n_initial),
            self.bounds_[:, 0], self.bounds_[:, 1])
        m = 1 << max(1, math.ceil(math.log2(self.n_candidates)))
        self._sobol_u = qmc.Sobol(d=d, scramble=True, seed=self.seed + 1).random(m)
        self.theta_: np.ndarray | None = None
        self._gp: GaussianProcess | None = None
        self._gp_key: tuple[int, tuple[float, ...] | None] | None = None

    def _extra_state(self) -> dict[str, Any]:
        return {"theta": None if self.theta_ is None else self.theta_.tolist()}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        t = state.get("theta")
        self.theta_ = None if t is None else np.asarray(t, dtype=float)

    def _fitted_gp(self, *, commit: bool) -> GaussianProcess:
        """GP on the current observations, hyperparameters warm-started from the last
        suggestion's fit (``theta_``).

        Only suggestions ``commit`` the fit as the next warm start: ``best_point()`` and
        ``posterior()`` fit the same GP but leave ``theta_`` alone, so asking for the best never
        changes later suggestions. The fit is cached by (n, warm start), so a suggestion after a
        best at the same n reuses it instead of refitting."""
        key = (self.n_observed, None if self.theta_ is None else tuple(self.theta_.tolist()))
        gp = self._gp if self._gp is not None and self._gp_key == key else None
        if gp is None:
            gp = GaussianProcess(x_bounds=self.bounds_, n_restarts=self.n_restarts,
                                 seed=self.seed)
            gp.fit(self.X_, self.y_, warm_start=self.theta_)
            self._gp, self._gp_key = gp, key
        if commit:
            self.theta_ = gp.theta_
        return gp

    def _xi_now(self) -> float:
        """Exploration margin of EI for the next probe: ``xi`` (standardized output units)
        after the initial design, decaying linearly to 0 at the last probe, so early probes
        explore and the last ones refine the incumbent (the budget is known in advance)."""
        left = self.n_probes - self.n_observed
        span = max(1, self.n_probes - self.n_initial)
        return float(self.xi) * min(1.0, max(0.0, (left - 1) / span))

    def _acquisition(self, gp: GaussianProcess) -> Acquisition:
        return Acquisition(gp, float(self.y_.max()), xi=self._xi_now())

    def _propose(self) -> np.ndarray:
        n = self.n_observed
        if n < self.n_initial:
            return self.initial_design_[n].copy()
        lo, w = self.bounds_[:, 0], self.bounds_[:, 1] - self.bounds_[:, 0]
        if np.ptp(self.y_) == 0.0:
            # all metrics equal (typically all 0: no grasp yet): the GP says nothing about
            # where the metric is larger, so keep filling the box (scrambled Sobol sequence)
            return lo + self._sobol_u[n % self._sobol_u.shape[0]] * w
        gp = self._fitted_gp(commit=True)
        acq = self._acquisition(gp)
        rng = np.random.default_rng([self.seed, n])
        shift = rng.random(lo.shape[0])
        # global shifted-Sobol candidates plus a local cloud around the incumbent, which the
        # coarse global set cannot resolve once the search has converged
        u_best = (self.X_[int(np.argmax(self.y_))] - lo) / w
        local = np.clip(u_best + self.local_scale * rng.standard_normal(
            (self.n_local, lo.shape[0])), 0.0, 1.0)
        U = np.vstack([(self._sobol_u[: self.n_candidates] + shift) % 1.0, local])
        vals = acq.value_unit(U)  # the GP's unit cube is the box: no conversions
        order = np.argsort(-vals)
        best_u, best_v = U[order[0]], float(vals[order[0]])

        scale = best_v if best_v > 0 else 1.0  # O(1) objective for L-BFGS-B's tolerances
        best = [best_u, best_v]
        budget = [0]

        def neg(u: np.ndarray) -> tuple[float, np.ndarray]:
            if budget[0] <= 0:
                raise _PolishBudgetError
            budget[0] -= 1
            v, g = acq.value_and_grad_unit(u)
            if v > best[1]:
                best[0], best[1] = np.clip(u, 0.0, 1.0), v
            return -v / scale, -g / scale

        for i in order[: self.n_polish]:
            budget[0] = self.polish_evals
            with contextlib.suppress(_PolishBudgetError):
                minimize(neg, U[i], jac=True, method="L-BFGS-B",
                         bounds=[(0.0, 1.0)] * lo.shape[0], options={"maxiter": 10})
        best_u, best_v = best
        self.last_acquisition_ = best_v
        return lo + best_u * w

    def _scores(self, gp: GaussianProcess) -> np.ndarray:
        return gp.predict(self.X_)

    _criterion = "posterior mean"

    def best_point(self) -> BestPoint:
        self._ensure_setup()
        if self.n_observed < 2:
            return super().best_point()
        with _one_thread():
            scores = self._scores(self._fitted_gp(commit=False))
        i = int(np.argmax(scores))
        return BestPoint(self.X_[i].copy(), float(scores[i]), float(self.y_[i]), i,
                         self._criterion)

    def posterior(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """GP posterior mean and std at ``X`` on the current observations (for plots)."""
        self._ensure_setup()
        if self.n_observed < 1:
            raise HapticExploreError("no observation yet: tell() at least one probe first")
        return self._fitted_gp(commit=False).predict(X, return_std=True)


class UnscentedBayesOpt(BayesOpt):
    """Unscented BO (Nogueira et al. 2016, paper 003 eq. 3): next probe by the unscented EI
    sum_i w_i EI(x_i) over the sigma points of N(x, Sigma_x); ``best_point()`` is the evaluated
    point with the highest unscented expected outcome sum_i w_i mu(x_i).

    ``input_noise_cov`` is Sigma_x (d, d) in the box's units (squared), e.g. the hand placement
    error; ``kappa`` scales the sigma points (w0 = kappa / (d + kappa))."""

    method = "ubo"
    _param_names = (*BayesOpt._param_names, "input_noise_cov", "kappa")

    def __init__(self, *, bounds: Any, input_noise_cov: Any, kappa: float = 1.0,
                 n_probes: int = 50, n_initial: int = 10, xi: float = 0.02,
                 n_candidates: int = 256, n_polish: int = 2, n_restarts: int = 1,
                 seed: int = 0) -> None:
        super().__init__(bounds=bounds, n_probes=n_probes, n_initial=n_initial, xi=xi,
                         n_candidates=n_candidates, n_polish=n_polish, n_restarts=n_restarts,
                         seed=seed)
        self.input_noise_cov = input_noise_cov
        self.kappa = kappa

    def _validate_params(self) -> None:
        super()._validate_params()
        d = self.bounds_.shape[0]
        S = np.asarray(self.input_noise_cov, dtype=float)
        if S.shape != (d, d) or not np.all(np.isfinite(S)):
            raise ValueError(f"input_noise_cov must be a finite ({d}, {d}) matrix, got "
                             f"{np.asarray(self.input_noise_cov).tolist()}")
        self.offsets_, self.weights_ = sigma_offsets(S, float(self.kappa), d)

    def _acquisition(self, gp: GaussianProcess) -> Acquisition:
        w = self.bounds_[:, 1] - self.bounds_[:, 0]
        return Acquisition(gp, float(self.y_.max()), xi=self._xi_now(),
                           offsets=self.offsets_ / w, weights=self.weights_)

    _criterion = "unscented posterior mean"

    def _scores(self, gp: GaussianProcess) -> np.ndarray:
        P = (self.X_[:, None, :] + self.offsets_[None, :, :]).reshape(-1, self.X_.shape[1])
        return gp.predict(P).reshape(self.n_observed, -1) @ self.weights_


_CLASSES: dict[str, type[Explorer]] = {
    "grid": UniformGrid, "uniform": UniformGrid, "uni": UniformGrid,
    "bo": BayesOpt, "ubo": UnscentedBayesOpt,
}


def explorer_class(method: str) -> type[Explorer]:
    """Explorer class by method name: 'grid' (alias 'uniform', 'uni'), 'bo', 'ubo'."""
    try:
        return _CLASSES[str(method).lower()]
    except KeyError:
        raise ValueError(f"method must be one of 'grid', 'bo', 'ubo', got {method!r}") from None


def make_explorer(method: str, **params: Any) -> Explorer:
    """Construct an explorer by method name with keyword parameters."""
    return explorer_class(method)(**params)


MAX_RUN_ID_LENGTH = 64
"""Longest run id: its file name `<run_id>.json` stays far below file systems' 255 bytes."""


class RunStore:
    """Exploration runs by id, each persisted to ``<directory>/<run_id>.json`` after every
    change, reloaded on construction (a restarted server continues its runs; unreadable files
    are listed in ``load_errors`` instead of stopping the server).
    ``directory=None`` keeps runs in memory only."""

    def __init__(self, directory: str | os.PathLike[str] | None = None) -> None:
        self.directory = None if directory is None else Path(directory)
        self._runs: dict[str, Explorer] = {}
        self.load_errors: dict[str, str] = {}  # run id -> why its file could not be restored
        if self.directory is not None:
            self.directory.mkdir(parents=True, exist_ok=True)
            for p in sorted(self.directory.glob("*.json")):
                try:
                    self._runs[p.stem] = Explorer.load(p)
                except (OSError, ValueError, KeyError, TypeError) as e:
                    self.load_errors[p.stem] = f"{type(e).__name__}: {e}"

    def _path(self, run_id: str) -> Path | None:
        return None if self.directory is None else self.directory / f"{run_id}.json"

    def _persist(self, run_id: str) -> None:
        p = self._path(run_id)
        if p is not None:
            self._runs[run_id].save(p)

    def create(self, method: str, *, run_id: str | None = None, **params: Any) -> str:
        """Start a run of ``method`` ('grid', 'bo', 'ubo'); returns its id."""
        rid = uuid.uuid4().hex[:12] if run_id is None else str(run_id)
        if not rid or not all(c.isalnum() or c in "-_" for c in rid):
            raise ValueError(f"run_id must be letters, digits, '-' or '_', got {run_id!r}")
        if len(rid) > MAX_RUN_ID_LENGTH:
            raise ValueError(f"run_id must be at most {MAX_RUN_ID_LENGTH} characters, got "
                             f"{len(rid)}")
        if rid in self._runs:
            raise ValueError(f"run_id {rid!r} already exists")
        ex = make_explorer(method, **params)
        ex._ensure_setup()
        path = self._path(rid)
        if path is not None:
            ex.save(path)  # before the run is held: a run whose file cannot be written is no run
        self._runs[rid] = ex
        return rid

    def get(self, run_id: str) -> Explorer:
        try:
            return self._runs[run_id]
        except KeyError:
            raise UnknownRunError(f"unknown run id {run_id!r}") from None

    def run_ids(self) -> list[str]:
        return sorted(self._runs)

    def ask(self, run_id: str) -> np.ndarray:
        ex = self.get(run_id)
        had_pending = ex.pending_ is not None
        x = ex.ask()
        if not had_pending:
            self._persist(run_id)
        return x

    def tell(self, run_id: str, x: Any, metric: float) -> None:
        self.get(run_id).tell(x, metric)
        self._persist(run_id)

    def best(self, run_id: str) -> BestPoint:
        return self.get(run_id).best_point()

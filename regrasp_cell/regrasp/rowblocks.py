"""Where the CV objectives' sums over query rows run: in this process or on Ray (issue 21).

An objective (bandwidth.py, engine "pairs") hands its data to an executor once, as a RowWork:
for a range of query rows it returns one row of partial sums (value terms, then gradient
terms) per block of `block_rows` rows.  The objective adds the blocks in their order
(`add_blocks`), whoever computed them, so the answer does not depend on the number of Ray
workers or the order their answers arrive in.  InProcess computes every block in one call;
RayBlocks puts the RowWork in the object store once per objective (once per fit), a pool of
Ray actors of one CPU each keeps it, and each evaluation runs contiguous runs of blocks on
them, gathered in the order they were sent.

Starting or joining Ray is the caller's (regrasp_cell.shards.campaign.ray_session, the same
start-up as the sharded campaigns); RayBlocks uses the Ray this process is connected to.
Hand-written because Ray maps calls but does not fix the order of a floating-point reduction.
"""

from __future__ import annotations

import contextlib
import contextvars
import itertools
import re
import socket
import weakref
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

SUM_BLOCK_ROWS = 64
"""Query rows whose terms are summed together before the blocks are added in order: the unit of
the fixed order of addition (a Ray call computes whole blocks)."""

CALLS_PER_ACTOR = 2
"""Calls per actor (one per CPU of the cluster) for one evaluation (blocks allowing): a second
call per actor evens out calls that take unequal times."""

RAY_MIN_PAIRS = 4_000_000
"""Objectives with fewer pairs per evaluation run in process even under Ray: a round of actor
calls costs more than their evaluation (at 600 trials, 360 000 pairs: 85 ms on the actors
against 47 ms in process, eval_ms_ray_600 in docs/benchmarks.md; pairsum.PARALLEL_MIN_PAIRS
is the same limit for numba's threads)."""

IN_PROCESS = ""
LOCAL = "local"
AUTO = "auto"
_HOST_PORT = re.compile(r"^(ray://)?([A-Za-z0-9._-]+):(\d{1,5})$")
PROBE_TIMEOUT_S = 5.0
"""How long fit_on waits for a TCP answer at HOST:PORT before it gives up (ray.init itself
retries an address where nothing listens for minutes)."""


def check_ray_address(value: str, field_name: str = "ray_address") -> str:
    """A Ray address as the sharded campaigns take it: "" (in process, no Ray), "local" (a Ray
    started for the fit), "auto" (the running cluster of $RAY_ADDRESS or this machine),
    HOST:PORT or ray://HOST:PORT.  ValueError naming field_name otherwise."""
    if not isinstance(value, str):
        raise ValueError(f"{field_name}: expected a string, got {value!r}")
    match = _HOST_PORT.match(value)
    if value in (IN_PROCESS, LOCAL, AUTO) or (match and 0 < int(match.group(3)) < 65536):
        return value
    raise ValueError(f"{field_name}: expected '' (in process), '{LOCAL}', '{AUTO}', HOST:PORT "
                     f"or ray://HOST:PORT, got {value!r}")


class RowWork(Protocol):
    """An objective's data, and its partial sums for a range of query rows."""

    n_rows: int
    n_pairs: int
    """Pairs of one evaluation (its cost)."""
    block_rows: int

    def terms(self, h: np.ndarray, start: int, stop: int, with_grad: bool,
              serial: bool) -> np.ndarray:
        """(blocks, k) partial sums of the rows start:stop (start a multiple of block_rows);
        serial: one thread."""
        ...


def block_sums(terms: np.ndarray, block_rows: int = SUM_BLOCK_ROWS) -> np.ndarray:
    """Per-row terms (rows, k) -> per-block sums (blocks, k), blocks of block_rows rows."""
    terms = np.asarray(terms, dtype=np.float64)
    if terms.ndim == 1:
        terms = terms[:, None]
    return np.add.reduceat(terms, np.arange(0, terms.shape[0], block_rows), axis=0)


def add_blocks(parts: np.ndarray) -> np.ndarray:
    """The blocks' partial sums added one after the other, first to last (the fixed order)."""
    total = parts[0].copy()
    for row in parts[1:]:
        total += row
    return total


Evaluate = Callable[[np.ndarray, bool], np.ndarray]
"""A bound RowWork: (h, with_grad) -> the sum of its blocks in order."""


@dataclass
class ExecutionRecord:
    """What ran where during a fit (for its log and answer)."""

    where: str
    workers: int = 0
    nodes: int = 0
    on_ray: int = 0
    """objectives whose evaluations ran on Ray"""
    in_process: int = 0
    """objectives run in process (below min_pairs, or no Ray)"""
    calls: int = 0
    evaluations: int = 0

    def describe(self) -> str:
        if not self.workers:
            return f"in process ({self.in_process} objectives)"
        return (f"on Ray at {self.where} ({self.workers} workers on {self.nodes} node(s)): "
                f"{self.on_ray} objectives, {self.evaluations} evaluations in {self.calls} "
                f"calls; {self.in_process} small objectives in process")


class InProcess:
    """Every block in this process, in one call (numba's threads for large sums)."""

    def __init__(self) -> None:
        self.record = ExecutionRecord(where="in process")

    def on_ray(self, n_pairs: int) -> bool:
        """Whether an objective of n_pairs pairs per evaluation would run on Ray: never."""
        return False

    def bind(self, work: RowWork) -> Evaluate:
        self.record.in_process += 1

        def evaluate(h: np.ndarray, with_grad: bool) -> np.ndarray:
            return add_blocks(work.terms(h, 0, work.n_rows, with_grad, False))

        return evaluate


class _BlockWorker:
    """A Ray actor of one CPU that keeps the RowWorks of a fit (each sent to it once) and
    computes ranges of their blocks on one thread."""

    def __init__(self) -> None:
        self._works: dict[int, RowWork] = {}

    def hold(self, key: int, work: RowWork) -> None:
        self._works[key] = work

    def drop(self, key: int) -> None:
        self._works.pop(key, None)

    def terms(self, key: int, h: np.ndarray, start: int, stop: int,
              with_grad: bool) -> np.ndarray:
        return self._works[key].terms(h, start, stop, with_grad, True)


@dataclass
class RayBlocks:
    """Evaluations on a pool of Ray actors, one per CPU of the Ray this process is connected
    to (ray.init first), spread over its nodes.  Each objective's RowWork goes to the object
    store once and every actor keeps it; an evaluation sends only the bandwidths.  (Plain
    tasks, which fetch the data at every call, took three times as long per evaluation:
    eval_ms_actors_vs_tasks in docs/benchmarks.md.)  The actors hold their CPUs until close().

    address: how it was reached (for the record); min_pairs: smaller objectives run in
    process (RAY_MIN_PAIRS; 0 sends every one to Ray)."""

    address: str
    min_pairs: int = RAY_MIN_PAIRS
    record: ExecutionRecord = field(init=False)

    def __post_init__(self) -> None:
        import ray

        if not ray.is_initialized():
            raise RuntimeError("RayBlocks: connect to Ray first (shards.campaign.ray_session)")
        workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        nodes = sum(1 for node in ray.nodes() if node.get("Alive"))
        self.record = ExecutionRecord(where=self.address, workers=workers, nodes=nodes)
        self._in_process = InProcess()
        self._actors: list = []
        self._keys = itertools.count()

    def _pool(self) -> list:
        if not self._actors:
            import ray

            worker = ray.remote(num_cpus=1, scheduling_strategy="SPREAD")(_BlockWorker)
            self._actors = [worker.remote() for _ in range(self.record.workers)]
        return self._actors

    def on_ray(self, n_pairs: int) -> bool:
        """Whether bind sends an objective of n_pairs pairs per evaluation to the actors (at
        least min_pairs) or keeps it in process."""
        return n_pairs >= self.min_pairs

    def bind(self, work: RowWork) -> Evaluate:
        if not self.on_ray(work.n_pairs):
            self.record.in_process += 1
            return self._in_process.bind(work)
        import ray

        actors, key = self._pool(), next(self._keys)
        ref = ray.put(work)
        ray.get([actor.hold.remote(key, ref) for actor in actors])
        self.record.on_ray += 1
        n_blocks = -(-work.n_rows // work.block_rows)
        calls = min(n_blocks, len(actors) * CALLS_PER_ACTOR)
        edges = [work.block_rows * (n_blocks * t // calls) for t in range(calls)]
        ranges = list(zip(edges, [*edges[1:], work.n_rows], strict=True))

        def evaluate(h: np.ndarray, with_grad: bool) -> np.ndarray:
            pending = [actors[t % len(actors)].terms.remote(key, h, a, b, with_grad)
                       for t, (a, b) in enumerate(ranges)]
            self.record.evaluations += 1
            self.record.calls += len(pending)
            return add_blocks(np.vstack(ray.get(pending)))

        # the actors forget the work with the objective that uses it
        weakref.finalize(evaluate, _drop, actors, key)
        return evaluate

    def close(self) -> None:
        """End the actors (their CPUs go back to the cluster)."""
        import ray

        for actor in self._actors:
            ray.kill(actor)
        self._actors = []


def _drop(actors: list, key: int) -> None:
    import ray

    if not ray.is_initialized():
        return  # Ray has shut down, its actors with it; a call now would start a new Ray
    for actor in actors:
        actor.drop.remote(key)


Executor = InProcess | RayBlocks

_ACTIVE: contextvars.ContextVar[Executor | None] = contextvars.ContextVar(
    "regrasp_row_executor", default=None)


def current_executor() -> Executor:
    """The executor objectives built now use: the one `executing` set, else in process."""
    return _ACTIVE.get() or InProcess()


@contextlib.contextmanager
def executing(executor: Executor) -> Iterator[Executor]:
    """Objectives built inside (e.g. by RegraspModels.fit) run their sums on executor."""
    token = _ACTIVE.set(executor)
    try:
        yield executor
    finally:
        _ACTIVE.reset(token)


@contextlib.contextmanager
def fit_on(address: str, *, min_pairs: int | None = None,
           field_name: str = "ray_address") -> Iterator[Executor]:
    """Objectives built inside the with block run their sums where address says
    (check_ray_address: "" in process; otherwise Ray, joined or started with the sharded
    campaigns' start-up and shut down at the end; min_pairs: RayBlocks', RAY_MIN_PAIRS by
    default).  ValueError naming ray_address when the
    address is malformed or no Ray answers there (field_name: what the caller calls it)."""
    check_ray_address(address, field_name)
    if address == IN_PROCESS:
        with executing(InProcess()) as executor:
            yield executor
        return
    match = _HOST_PORT.match(address)
    if match:
        try:
            socket.create_connection((match.group(2), int(match.group(3))),
                                     timeout=PROBE_TIMEOUT_S).close()
        except OSError as error:
            raise ValueError(f"{field_name}: no Ray cluster answers at {address!r}: "
                             f"{error}") from None
    # the campaigns' Ray start-up, imported only here: its module brings in the cell tools
    from regrasp_cell.shards.campaign import ray_session

    with contextlib.ExitStack() as stack:
        try:
            stack.enter_context(ray_session(address))
        except ConnectionError as error:
            raise ValueError(f"{field_name}: no Ray cluster answers at {address!r}: "
                             f"{error}") from None
        executor = RayBlocks(address, RAY_MIN_PAIRS if min_pairs is None else min_pairs)
        stack.callback(executor.close)
        with executing(executor):
            yield executor

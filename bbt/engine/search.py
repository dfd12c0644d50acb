"""The belief-search engine shared by every planner.

BBT and RRBT differ only in *when* they sample and *which* belief nodes they expand; the
graph (RRG-D), propagation, chance constraints and the partial order are this one engine.
"""

from __future__ import annotations

import enum
import signal
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from bbt.engine import instrument as _instr
from bbt.engine import kernels as _kernels
from bbt.engine.belief import DOMINATED, BeliefNode, BeliefTree
from bbt.engine.graph import Graph, Sampler
from bbt.engine.propagation import REASONS, Propagator

__all__ = ["Status", "Termination", "PlannerSettings", "BeliefPlanner", "Solution"]


class Status(enum.Enum):
    """Outcome of a planning run; truthy only when a solution was found."""

    SOLVED = "solved"
    NO_SOLUTION = "no_solution"

    def __bool__(self) -> bool:
        return self is Status.SOLVED


STOP_MODES = ("first", "time", "exhaust")


@dataclass
class Termination:
    """When to stop (composable budgets).

    ``stop``: ``"first"`` stops at the first solution, ``"time"`` runs until ``time_limit``,
    ``"exhaust"`` runs until the sample budget is used up and both queues are empty.
    ``time_limit`` (seconds) and ``max_samples`` always apply when set.
    """

    stop: str = "first"
    time_limit: float | None = None
    max_samples: int | None = 1000

    def __post_init__(self) -> None:
        if self.stop not in STOP_MODES:
            raise ValueError(f"stop must be one of {', '.join(STOP_MODES)}, got {self.stop!r}")
        if self.time_limit is not None and not self.time_limit > 0:
            raise ValueError(f"time_limit must be positive, got {self.time_limit}")
        if self.max_samples is not None and self.max_samples < 0:
            raise ValueError(f"max_samples must be >= 0, got {self.max_samples}")
        if self.stop == "time" and self.time_limit is None:
            raise ValueError("stop='time' needs a time_limit")
        if self.stop == "exhaust" and self.max_samples is None:
            raise ValueError("stop='exhaust' needs a sample budget (max_samples)")


@dataclass
class PlannerSettings:
    """Tunables shared by the planners (each with its range)."""

    batch_size: int = 20            # m, samples per RRG-D batch (BBT), >= 1
    rounds_per_batch: int = 4       # BBT: inner-loop rounds before NewBatch, >= 1
    gamma: float = 10.0             # RRG radius constant, > 0
    max_radius: float = 2.5         # RRG radius cap (eta), > 0
    max_neighbors: int = 10         # cap on Near(), >= 1
    epsilon: float = 0.0            # relaxation of the partial order (RRBT), >= 0
    chunk: int = 256                # (node, edge) pairs per batched propagation call, >= 1
    reexpand: bool = False          # re-propagate re-queued nodes along edges already done
    order: str = "partial"          # "partial" (Bry & Roy) | "cost" (ablation: cost only)
    metric_weights: list | None = None
    informed_sampling: bool = True  # informed planner: sample where a path could beat c*

    def __post_init__(self) -> None:
        for nm, lo in (("batch_size", 1), ("rounds_per_batch", 1), ("max_neighbors", 1),
                       ("chunk", 1)):
            if int(getattr(self, nm)) < lo:
                raise ValueError(f"planner.{nm} must be >= {lo}")
        for nm in ("gamma", "max_radius"):
            if not getattr(self, nm) > 0:
                raise ValueError(f"planner.{nm} must be > 0")
        if self.epsilon < 0:
            raise ValueError("planner.epsilon must be >= 0")


@dataclass
class Solution:
    """A solution snapshot: kept even if its nodes are later pruned from the tree."""

    cost: float
    node_id: int
    edge_ids: list[int]
    vertex_ids: list[int]
    time_s: float
    propagations: int


@dataclass
class RunStats:
    propagations: int = 0
    steps: int = 0
    rejected: Counter = field(default_factory=Counter)
    expansions: int = 0
    batches: int = 0


class BeliefPlanner:
    """Common machinery: graph, belief tree, batched expansion, solutions, budgets."""

    name = "base"

    def __init__(self, problem, *, seed: int = 0, termination: Termination | None = None,
                 settings: PlannerSettings | None = None, steering=None,
                 progress=None) -> None:
        _kernels.warm_up()      # load the compiled kernels before any clock runs
        self.problem = problem
        self.progress = progress
        self.seed = int(seed)
        self.term = termination or Termination()
        self.settings = settings or PlannerSettings()
        s = self.settings
        self.model = problem.model
        self.env = problem.environment
        self.steering = steering if steering is not None else problem.make_steering()
        caps = getattr(self.steering, "capabilities", frozenset())
        if "linear" in caps and not getattr(self.model, "is_linear", False):
            raise ValueError(f"steering backend {getattr(self.steering, 'name', '?')!r} "
                             f"supports linear models only; {self.model.name!r} is not linear")
        self.chance = problem.make_chance()
        self.goal_constraint = problem.make_goal_constraint()
        self.sampler = Sampler(problem.sample_low, problem.sample_high, self.env,
                               self.model.position, seed=self.seed)
        self.graph = Graph(self.steering, self.env, self.model, self.sampler,
                           gamma=s.gamma, max_radius=s.max_radius, max_neighbors=s.max_neighbors,
                           metric_weights=s.metric_weights)
        self.tree = BeliefTree(epsilon=s.epsilon, order=s.order)
        self.prop = Propagator(self.model, problem.R, self.chance,
                               margin_sigma=problem.sensing_margin)
        self.stats = RunStats()
        self.v_start = self.graph.add_vertex(problem.x0)
        self.v_goal = self.graph.add_vertex(problem.goal.state)
        self.root = self.tree.add_root(self.v_start, problem.P0, problem.Pt0)
        pos = list(self.model.position)
        p0 = self.chance.probabilities(problem.x0[pos][None], problem.P0[np.ix_(pos, pos)][None],
                                       self.env.clearance(problem.x0[pos][None]))[0]
        self.start_prob = float(p0)
        self.best: Solution | None = None
        self.trace: list[tuple[float, float]] = []
        self.first_solution_time: float | None = None
        self.first_solution_propagations: int | None = None
        self.interrupted = False
        self._t0 = 0.0

    # -- budgets ----------------------------------------------------------------------------
    def elapsed(self) -> float:
        return time.perf_counter() - self._t0

    def out_of_time(self) -> bool:
        if _instr.stop_requested(self):     # a benchmark's stop rule (off: always False)
            return True
        return self.term.time_limit is not None and self.elapsed() >= self.term.time_limit

    def samples_left(self) -> bool:
        return self.term.max_samples is None or self.graph.samples < self.term.max_samples

    def should_stop(self) -> bool:
        """Terminate: the stop mode's condition or a budget is met."""
        if self.interrupted or self.out_of_time():
            return True
        return self.term.stop == "first" and self.best is not None

    # -- the expansion step ------------------------------------------------------------------
    def expand(self, nodes: list[BeliefNode]) -> list[BeliefNode]:
        """Propagate each alive node along every outgoing edge of its vertex, append results.

        Out-edges are only ever appended to a vertex, and propagation is deterministic, so a
        node that RRG-D re-queues (its vertex gained an edge) is propagated only along the
        edges it has not been propagated along yet: along the old ones it would reproduce
        nodes that are already in the tree or were already rejected.  ``reexpand=True``
        re-propagates along all of them, literally as Algorithm 1 reads.

        All (node, edge) pairs are propagated in batched calls of ``settings.chunk`` pairs;
        the results are appended in node order (least cost first), skipping those whose
        source node was pruned meanwhile.  Returns the nodes that were added.
        """
        pairs: list[tuple[BeliefNode, int]] = []
        first = 0
        for nd in nodes:
            if nd.alive:
                out = self.graph.out[nd.vertex]
                if not self.settings.reexpand:
                    first = nd.expanded
                pairs.extend((nd, eid) for eid in out[first:])
                nd.expanded = len(out)
        added: list[BeliefNode] = []
        chunk = self.settings.chunk
        for start in range(0, len(pairs), chunk):
            part = [p for p in pairs[start:start + chunk] if p[0].alive]
            if not part:
                continue
            edges = [self.graph.edges[eid].data for _, eid in part]
            res = self.prop.batch(np.stack([nd.P for nd, _ in part]),
                                  np.stack([nd.Pt for nd, _ in part]), edges)
            self.stats.propagations += len(part)
            self.stats.steps += res.steps
            ok = np.flatnonzero(res.ok)
            for i in np.flatnonzero(~res.ok).tolist():
                self.stats.rejected[REASONS[int(res.reason[i])]] += 1
            if ok.size:
                ges = [self.graph.edges[part[i][1]] for i in ok.tolist()]
                srcs = [part[i][0] for i in ok.tolist()]
                new_nodes, status = self.tree.append_batch(
                    [ge.target for ge in ges], res.P[ok], res.Pt[ok],
                    np.array([nd.cost for nd in srcs]) + res.cost[ok],
                    [nd.id for nd in srcs], [ge.id for ge in ges], res.max_prob[ok])
                self.stats.rejected["dominated"] += int(np.count_nonzero(status == DOMINATED))
                for new in new_nodes:
                    if new is not None:
                        added.append(new)
                        if new.vertex == self.v_goal:
                            self._consider_solution(new)
            if self.out_of_time() or self.interrupted:
                break
        self.stats.expansions += sum(1 for nd in nodes if nd.alive)
        return added

    def _consider_solution(self, node: BeliefNode) -> None:
        if self.best is not None and node.cost >= self.best.cost:
            return
        if self.goal_constraint.active:
            ok, _ = self.goal_constraint.check(self.problem.goal.state, node.P)
            if not ok:
                self.stats.rejected["goal_constraint"] += 1
                return
        path = self.tree.path_to(node.id)
        sol = Solution(cost=node.cost, node_id=node.id, edge_ids=[p.edge for p in path[1:]],
                       vertex_ids=[p.vertex for p in path], time_s=self.elapsed(),
                       propagations=self.stats.propagations)
        if self.best is None:
            self.first_solution_time = sol.time_s
            self.first_solution_propagations = sol.propagations
        self.best = sol
        self.trace.append((sol.time_s, sol.cost))
        _instr.event("solution", self)

    def report(self) -> None:
        """Hand a progress snapshot to the ``progress`` callback (after each batch/sample)."""
        _instr.event("report", self)
        if self.progress is not None:
            self.progress({
                "elapsed_s": self.elapsed(), "samples": self.graph.samples,
                "vertices": len(self.graph.states), "belief_nodes": self.tree.alive_count(),
                "propagations": self.stats.propagations,
                "best_cost": None if self.best is None else self.best.cost,
            })

    def queue_vertex(self, queue, vertex: int) -> None:
        """RRG-D's ``Q <- Q U v.N``: the vertex's alive nodes enter ``queue`` (a dict)."""
        for nid in self.tree.at_vertex.get(vertex, ()):
            queue[nid] = None

    # -- running -------------------------------------------------------------------------------
    def solve(self):
        """Plan until the termination condition; returns a :class:`bbt.engine.result.PlanResult`."""
        from bbt.engine.result import PlanResult

        self._t0 = time.perf_counter()
        if self.start_prob >= self.chance.delta:
            return PlanResult.from_planner(self, note="the start belief violates the chance "
                                           f"constraint (P = {self.start_prob:.3g})")
        restore = self._catch_sigint()
        _instr.event("start", self)
        try:
            self._run()
        except KeyboardInterrupt:
            self.interrupted = True
        finally:
            restore()
            _instr.event("run_end", self)
        return PlanResult.from_planner(self)

    def _catch_sigint(self):
        """While planning in the main thread, Ctrl-C sets ``interrupted`` (checked between
        batched calls) instead of raising inside numerical or compiled code; a second Ctrl-C
        raises KeyboardInterrupt as usual.  Returns the function that restores the previous
        handler."""
        if threading.current_thread() is not threading.main_thread():
            return lambda: None
        previous = signal.getsignal(signal.SIGINT)
        if previous is not signal.default_int_handler:
            return lambda: None        # someone else (e.g. a sweep) decides what Ctrl-C does

        def handler(signum, frame):
            if self.interrupted:
                raise KeyboardInterrupt
            self.interrupted = True

        signal.signal(signal.SIGINT, handler)
        return lambda: signal.signal(signal.SIGINT, previous)

    def _run(self) -> None:  # pragma: no cover - implemented by subclasses
        raise NotImplementedError

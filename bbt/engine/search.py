"""The belief-search engine shared by every planner.

BBT and RRBT differ only in *when* they sample and *which* belief nodes they expand; the
graph (RRG-D), propagation, chance constraints and the partial order are this one engine.
"""

from __future__ import annotations

import dataclasses
import signal
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from bbt.base.errors import ArgumentError, InputError, ParameterError
from bbt.base.params import Param, declared, validate
from bbt.base.protocols import Capability, Model, Status, SteeringBackend, check_protocol
from bbt.base.termination import (
    AnyOf,
    Interrupted,
    TerminationCondition,
)
from bbt.engine import instrument as _instr
from bbt.engine import kernels as _kernels
from bbt.engine.belief import DOMINATED, BeliefNode, BeliefTree
from bbt.engine.diagnosis import RejectionLog
from bbt.engine.footprint import collision_coords
from bbt.engine.goal import goal_constraint
from bbt.engine.graph import Graph, Sampler
from bbt.engine.propagation import REASONS, Propagator

__all__ = ["Status", "BeliefPlanner", "Solution", "ENGINE_PARAMS"]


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
    parked: int = 0          # nodes postponed by a planner's schedule (e.g. BBT's park)
    log: RejectionLog = field(default_factory=RejectionLog)   # for the diagnosis
    # (belief nodes created, vertices, edges, elapsed s) at every report(): the progress
    # the HTML report replays (bbt.engine.export)
    marks: list = field(default_factory=list)


#: The engine's parameters, shared by every planner built on :class:`BeliefPlanner`.
ENGINE_PARAMS = (
    Param("gamma", "float", None, "RRG radius constant: r = min(max_radius, "
          "gamma (log n / n)^(1/d))", gt=0, derived="1.5 gamma*_RRG of the free space"),
    Param("max_radius", "float", None, "cap of the RRG near radius (eta), in the sampling "
          "metric's units", gt=0, derived="0.2 x the sampling box's diagonal"),
    Param("max_neighbors", "int", None, "cap on the number of near vertices connected",
          ge=1, derived="k_RRG(n) = ceil(e (1 + 1/d) log n)"),
    Param("epsilon", "float", None, "relaxation of the partial order, a covariance (0: the "
          "exact order of Bry & Roy)", ge=0, derived="4e-3 x the covariance scale"),
    Param("epsilon_rel", "float", None, "relative relaxation of the partial order: the "
          "slack is epsilon + epsilon_rel x the pair's largest variance", ge=0,
          derived="0 when epsilon is set, else 0.1"),
    Param("order", "str", "partial", "dominance: partial order on (cost, P, P~), or cost "
          "only (ablation)", choices=("partial", "cost")),
    Param("metric_weights", "vector", None, "per-state weights of the nearest-neighbour "
          "metric", ge=0, derived="1 for every state"),
    Param("bridge", "float", None, "fraction of the samples drawn by the bridge test for "
          "narrow passages (0: uniform sampling only)", ge=0, lt=1,
          derived="1/3 when the widest route's narrowest gap (for a footprint: the room "
          "it leaves the footprint facing through it) is under half max_radius, else 0"),
    Param("bridge_std", "float", None, "standard deviation of the bridge test's offset, "
          "per position axis", gt=0, derived="0.5 x max_radius"),
    Param("chunk", "int", 256, "(node, edge) pairs per batched propagation call", ge=1),
    Param("reexpand", "bool", False, "re-propagate re-queued nodes along edges already "
          "propagated (Algorithm 1 literally; same result, more work)"),
    Param("pareto_index", "bool", True, "AppendBelief through per-vertex indexes of the "
          "belief sets and a compiled sequential pass (same decisions as the all-pairs "
          "test, which false selects)"),
)


class BeliefPlanner:
    """Common machinery: graph, belief tree, batched expansion, solutions, termination.

    Parameters
    ----------
    problem : bbt.base.problem.Problem
        What to plan.
    method : bbt.base.method.Method, optional
        How: steering backend, chance evaluator, controller weights and the planner
        parameters (those this planner declares are taken; default ``Method()``).
    seed : int
        Sampling seed (the same seed gives every planner the same sample sequence).
    steering : SteeringBackend, optional
        A backend object to use instead of the one ``method`` names.
    progress : callable, optional
        Called with a dict of counters after every batch (BBT) or sample (RRBT).
    **params
        Planner parameters overriding ``method.planner_params`` (see :attr:`params`).

    Subclasses declare their own parameters in a ``params`` tuple (added to
    :data:`ENGINE_PARAMS`) and implement :meth:`_run`; see the README's example planner.
    """

    name = "base"
    params = ENGINE_PARAMS

    def __init__(self, problem, method=None, *, seed: int = 0, steering=None, progress=None,
                 **params) -> None:
        from bbt.base.method import Method

        _kernels.warm_up()      # load the compiled kernels before any clock runs
        if method is None:
            method = Method()
        elif not isinstance(method, Method):
            raise ArgumentError(f"method must be a bbt.Method, got {type(method).__name__}")
        self.problem = problem
        self.method = method
        self.progress = progress
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ParameterError(f"seed: must be an integer >= 0, got {seed!r}")
        self.seed = int(seed)
        values = {**method.params_for(type(self)), **params}
        self._given = {k for k, v in values.items() if v is not None}
        self._declared = validate(declared(self), values, where="planner")
        self._steering_override = steering
        self._configured = False
        self.setup()

    # -- the Planner protocol -------------------------------------------------------------
    def setup(self) -> None:
        """Build the steering backend, the graph with the start and goal vertices, the
        belief tree with its root, and the evaluators (idempotent)."""
        if self._configured:
            return
        problem, method = self.problem, self.method
        check_protocol(problem.model, Model, "the model")
        self.model = problem.model
        self.env = problem.environment
        self._derive_settings()
        s = self.settings
        self.steering = (self._steering_override if self._steering_override is not None
                         else method.make_steering(problem, **self._derived_steering))
        check_protocol(self.steering, SteeringBackend, "the steering backend")
        if Capability.LINEAR in self.steering.capabilities and not self.model.is_linear:
            raise InputError(f"steering backend {self.steering.name!r} supports linear "
                                f"models only; {self.model.name!r} is not linear")
        if s.metric_weights is not None and len(s.metric_weights) != self.model.n:
            raise ParameterError(f"planner.metric_weights: expected {self.model.n} weights "
                                 f"(one per state), got {len(s.metric_weights)}")
        self.chance = method.make_chance(problem, **self._derived_chance)
        self.goal_constraint = goal_constraint(problem, self.method)
        marg = collision_coords(self.model, self.env)
        self.sampler = Sampler(problem.sample_low, problem.sample_high, self.env,
                               marg, seed=self.seed, bridge=s.bridge,
                               bridge_std=s.bridge_std)
        self.graph = Graph(self.steering, self.env, self.model, self.sampler,
                           gamma=s.gamma, max_radius=s.max_radius, max_neighbors=s.max_neighbors,
                           metric_weights=s.metric_weights,
                           sensor=getattr(problem, "sensor", None))
        self.tree = BeliefTree(epsilon=s.epsilon, order=s.order, rel=s.epsilon_rel,
                               index=s.pareto_index)
        self.prop = Propagator(self.model, self.R, self.chance,
                               margin_sigma=problem.sensing_margin,
                               sensor=getattr(problem, "sensor", None), marg=marg)
        self.stats = RunStats()
        self.v_start = self.graph.add_vertex(problem.x0)
        self.v_goal = self.graph.add_vertex(problem.goal.state)
        self.root = self.tree.add_root(self.v_start, problem.P0, problem.Pt0)
        pos = list(self.model.position)
        p0 = self.chance.probabilities(problem.x0[marg][None],
                                       problem.P0[np.ix_(marg, marg)][None],
                                       self.env.clearance(problem.x0[pos][None]))[0]
        self.start_prob = float(p0)
        self.best: Solution | None = None
        self.trace: list[tuple[float, float]] = []
        self.first_solution_time: float | None = None
        self.first_solution_propagations: int | None = None
        self.interrupted = False
        self.stop_reason: str | None = None
        self.term: TerminationCondition = Interrupted()
        self.sample_budget: int | None = None
        self._solved_once = False
        self._lower_bound: float | None = None
        self._t0 = time.perf_counter()
        self._configured = True
        self._setup_search()

    def _derive_settings(self) -> None:
        """Fill the parameters left unset from the problem's scale (:mod:`bbt.engine.
        defaults`), and record where every value came from in :attr:`provenance`."""
        from bbt.base.registry import CHANCE, STEERING
        from bbt.engine import defaults

        method = self.method
        values = dict(self._declared)
        self.scale = defaults.problem_scale(self.problem, values.get("metric_weights"),
                                            passages=values.get("bridge", 0) is None)
        derived = defaults.derive_planner(values, self.scale, given=self._given)
        prov: dict[str, dict] = {}
        for k, v in values.items():
            if k in derived:
                values[k] = derived[k][0]
                prov[f"planner.{k}"] = {"value": values[k], "source": "derived",
                                        "rule": derived[k][1]}
            else:
                prov[f"planner.{k}"] = {"value": v, "source": "file" if k in self._given
                                        else "default"}
        self.settings = SimpleNamespace(**values)
        self.scale = dataclasses.replace(self.scale, near_radius=values["max_radius"])
        Q, self.R = method.weights(self.problem)
        context = {"model": self.model, "Q": Q, "R": self.R, "problem": self.problem}
        self._derived_steering, self._derived_chance = {}, {}
        self.warnings: list[str] = []
        for table, reg, name, given, out in (
                ("steering", STEERING, method.steering, method.steering_params,
                 self._derived_steering),
                ("chance", CHANCE, method.chance, method.chance_params, self._derived_chance)):
            cls = reg.get(name)
            if table == "steering" and self._steering_override is not None:
                continue
            for k, (v, rule) in defaults.derive_plugin(cls, given, self.scale,
                                                       context).items():
                out[k] = v
                prov[f"{table}.{k}"] = {"value": v, "source": "derived", "rule": rule}
            for k, p in reg.params(name).items():
                if k in given:
                    prov[f"{table}.{k}"] = {"value": given[k], "source": "file"}
                elif f"{table}.{k}" not in prov:
                    prov[f"{table}.{k}"] = {"value": p.default, "source": "default"}
            check = getattr(cls, "check_settings", None)
            if check is not None:
                self.warnings += check({**given, **out}, self.scale)
        self.provenance = prov

    def default_termination(self, stop: str | None = None, time_limit: float | None = None,
                            max_samples: int | None = None) -> TerminationCondition:
        """The method's termination with the derived sample budget where none is set
        (:func:`bbt.engine.defaults.default_max_samples`)."""
        from bbt.engine import defaults

        method = self.method
        if max_samples is None and method.max_samples is None:
            limit = time_limit if time_limit is not None else method.time_limit
            max_samples, rule = defaults.default_max_samples(limit, self.scale)
            self.provenance["planner.max_samples"] = {"value": max_samples,
                                                      "source": "derived", "rule": rule}
        else:
            self.provenance["planner.max_samples"] = {
                "value": max_samples if max_samples is not None else method.max_samples,
                "source": "file"}
        return method.termination(stop, time_limit, max_samples,
                                  unlimited=max_samples is None)

    def _setup_search(self) -> None:
        """Subclass hook: build the planner's own search state (called by :meth:`setup`)."""

    def clear(self) -> None:
        """Forget the graph, the tree and the solutions; the next solve starts afresh."""
        self._configured = False
        self.setup()

    # -- SearchProgress (what termination conditions read) ---------------------------------
    @property
    def samples(self) -> int:
        return self.graph.samples

    @property
    def best_cost(self) -> float | None:
        return None if self.best is None else self.best.cost

    def cost_lower_bound(self) -> float | None:
        """A lower bound on the cost of any solution, where the steering can give one:
        the nominal cost of the best direct connection from the start to the goal (a
        path through the graph is a feasible trajectory of the same steering problem, and
        the feedback cost is nonnegative).  ``None`` if the backend cannot bound it."""
        if self.best is None or Capability.COST_BOUND not in self.steering.capabilities:
            return None
        if self._lower_bound is None:
            # any better path costs less than the first solution, so a bound tabulated up
            # to that cost bounds the optimum for the rest of the run
            bound = self.steering.cost_bound(self.best.cost)
            if bound is None:
                return None
            self._lower_bound = float(bound(self.problem.x0[None],
                                            self.problem.goal.state[None])[0])
        return self._lower_bound

    # -- budgets ----------------------------------------------------------------------------
    def elapsed(self) -> float:
        return time.perf_counter() - self._t0

    def samples_left(self) -> bool:
        """Whether the termination condition's sample budget allows another sample."""
        return self.sample_budget is None or self.graph.samples < self.sample_budget

    def should_stop(self) -> bool:
        """The paper's ``Terminate``: whether the termination condition holds now (the
        reason is kept in :attr:`stop_reason`)."""
        if self.stop_reason is None:
            self.stop_reason = self.term.fired(self)
        return self.stop_reason is not None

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
        graph_out, gedges, tree = self.graph.out, self.graph.edges, self.tree
        reexpand = self.settings.reexpand
        src: list[BeliefNode] = []          # pair p: node src[p] along edge eids[p]
        eids: list[int] = []
        for nd in nodes:
            if nd.alive:
                out = graph_out[nd.vertex]
                first = 0 if reexpand else nd.expanded
                if len(out) > first:
                    eids += out[first:]
                    src += [nd] * (len(out) - first)
                nd.expanded = len(out)
        added: list[BeliefNode] = []
        chunk = self.settings.chunk
        for start in range(0, len(eids), chunk):
            part_src, part_eids = src[start:start + chunk], eids[start:start + chunk]
            if not all(nd.alive for nd in part_src):
                keep = [i for i, nd in enumerate(part_src) if nd.alive]
                if not keep:
                    continue
                part_src = [part_src[i] for i in keep]
                part_eids = [part_eids[i] for i in keep]
            ids = [nd.id for nd in part_src]
            edges = [gedges[eid].data for eid in part_eids]
            P0, Pt0 = tree.covariances(ids)
            res = self.prop.batch(P0, Pt0, edges)
            self.stats.propagations += len(part_src)
            self.stats.steps += res.steps
            ok = np.flatnonzero(res.ok)
            if ok.size < len(part_src):
                counts = np.bincount(res.reason[~res.ok], minlength=len(REASONS)).tolist()
                for code, c in enumerate(counts):
                    if c:
                        self.stats.rejected[REASONS[code]] += c
            self.stats.log.record(res, part_eids, edges)
            if ok.size:
                okl = ok.tolist()
                ges = [gedges[part_eids[i]] for i in okl]
                new_nodes, status = tree.append_batch(
                    [ge.target for ge in ges], res.P[ok], res.Pt[ok],
                    tree.costs(ids)[ok] + res.cost[ok],
                    [ids[i] for i in okl], [ge.id for ge in ges], res.max_prob[ok])
                self.stats.rejected["dominated"] += int(np.count_nonzero(status == DOMINATED))
                for new in new_nodes:
                    if new is not None:
                        added.append(new)
                        if new.vertex == self.v_goal:
                            self._consider_solution(new)
            if self.should_stop():
                break
        self.stats.expansions += sum(1 for nd in nodes if nd.alive)
        return added

    def _consider_solution(self, node: BeliefNode) -> None:
        if self.best is not None and node.cost >= self.best.cost:
            return
        if self.goal_constraint.active:
            ok, goal_prob = self.goal_constraint.check(self.problem.goal.state, node.P)
            if not ok:
                self.stats.rejected["goal_constraint"] += 1
                self.stats.log.goal(goal_prob, node.P)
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
        self.stats.marks.append((len(self.tree.nodes), len(self.graph.states),
                                 len(self.graph.edges), self.elapsed()))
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
    def solve(self, termination: TerminationCondition | None = None):
        """Plan until ``termination`` holds or the search is exhausted.

        ``termination`` defaults to the method's (``planner.stop``, ``time_limit``,
        ``max_samples``); an interrupt (Ctrl-C) always stops.  Returns a
        :class:`bbt.engine.result.PlanResult` (truthy only when solved) whose
        ``stop_reason`` says what ended the run.  Each call after the first starts a fresh
        search (:meth:`clear`) with the same seed, so results are reproducible.
        """
        from bbt.engine.result import PlanResult

        if termination is None:
            termination = self.default_termination()
        elif not isinstance(termination, TerminationCondition):
            raise ArgumentError("termination must be a TerminationCondition (see "
                                f"bbt.base.termination), got {type(termination).__name__}")
        if self._solved_once:
            self.clear()
        self._solved_once = True
        self.term = AnyOf(Interrupted(), termination)
        self.sample_budget = termination.sample_budget
        self.stop_reason = None
        self._t0 = time.perf_counter()
        if self.start_prob >= self.chance.delta:
            self.stop_reason = "start_infeasible"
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
        if self.interrupted:
            self.stop_reason = "interrupted"
        elif self.stop_reason is None:
            self.stop_reason = "exhausted"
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

"""Why a run found no solution: findings and the settings most likely to help.

:class:`RejectionLog` is filled cheaply during the run (by ``BeliefPlanner.expand`` and the
goal check): counts and a few of the most informative rejections -- the chance-rejected
(belief, edge) pairs whose worst step came closest to ``delta``, the rejections per edge,
and (capped, first come) the positions of rejected steps for the figure.  It never changes
a planning decision.

:func:`diagnose` reads what the planner holds after the run (graph, belief tree, counters,
the log) and checks, in order: the start belief violates the chance constraint; the start
vertex has no out-edge; the goal vertex has no in-edge; the near radius is too small for the
graph to connect; no nominal path from start to goal; a path exists but the beliefs along
it were rejected (chance constraint, goal constraint, dominance, non-finite covariances);
steering failures by reason; the budget that ended the run.  Each finding is a dict with a
``code``, a ``text`` and the numbers it quotes; the suggestions name real settings
(``planner.max_radius``, ``chance.delta``, ...) with values derived from the problem.
"""

from __future__ import annotations

import heapq
import math
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

__all__ = ["RejectionLog", "Diagnosis", "diagnose"]

_CHANCE = 1          # propagation.CHANCE (not imported: keep this module light)


class RejectionLog:
    """What the run rejected, kept small: counts, the ``keep`` tightest chance rejections,
    per-edge chance rejections, and at most ``max_points`` rejected step positions."""

    def __init__(self, keep: int = 5, max_points: int = 5000) -> None:
        self.keep = keep
        self.max_points = max_points
        self.chance = 0
        self._tight: list[tuple[float, int, dict]] = []   # max-heap on prob via -prob
        self._tie = 0
        self.per_edge: dict[int, list] = {}                # eid -> [count, min prob]
        self.points: list[tuple[float, float]] = []
        self.goal_rejected = 0
        self.best_goal_prob: float | None = None
        self.best_goal_cov: np.ndarray | None = None

    def record(self, res, eids, edges) -> None:
        """Chance rejections of one propagated chunk (``res`` a BatchResult, ``eids`` and
        ``edges`` the graph edge ids and EdgeData of its pairs)."""
        bad = np.flatnonzero(res.reason == _CHANCE)
        if not bad.size:
            return
        self.chance += int(bad.size)
        worst = res.worst_step
        probs = res.max_prob[bad]
        steps = (worst[bad] if worst is not None else np.zeros(bad.size, dtype=int)).tolist()
        be = [eids[i] for i in bad.tolist()]
        # per edge: count and least probability, edges in order of first appearance
        per_edge = self.per_edge
        if len(set(be)) == len(be):
            for eid, p in zip(be, probs.tolist(), strict=True):
                rec = per_edge.get(eid)
                if rec is None:
                    per_edge[eid] = [1, p]
                else:
                    rec[0] += 1
                    rec[1] = min(rec[1], p)
        else:
            ua, first, inv, cnt = np.unique(np.asarray(be), return_index=True,
                                            return_inverse=True, return_counts=True)
            low = np.full(ua.size, np.inf)
            np.minimum.at(low, inv.reshape(-1), probs)
            for j in np.argsort(first, kind="stable").tolist():
                eid, c, p = int(ua[j]), int(cnt[j]), float(low[j])
                rec = per_edge.get(eid)
                if rec is None:
                    per_edge[eid] = [c, p]
                else:
                    rec[0] += c
                    rec[1] = min(rec[1], p)
        room = self.max_points - len(self.points)
        for j in range(min(room, bad.size)):
            e = edges[bad[j]]
            k = steps[j]
            self.points.append((float(e.pos[k, 0]), float(e.pos[k, 1])))
        # the keep least probabilities: the bar only falls, so a rejection at or above
        # the bar of the full heap at the start can never enter
        tight = self._tight
        cand = range(bad.size)
        if len(tight) >= self.keep:
            cand = np.flatnonzero(probs < -tight[0][0]).tolist()
        for j in cand:
            p = float(probs[j])
            if len(tight) < self.keep or p < -tight[0][0]:
                i, k = int(bad[j]), steps[j]
                e = edges[i]
                item = (-p, self._tie, {"prob": p, "edge": be[j], "step": k, "steps": int(e.T),
                                        "position": [float(v) for v in e.pos[k]]})
                self._tie += 1
                if len(tight) < self.keep:
                    heapq.heappush(tight, item)
                else:
                    heapq.heapreplace(tight, item)

    def goal(self, prob: float | None, P: np.ndarray) -> None:
        """A goal belief that failed the goal constraint."""
        self.goal_rejected += 1
        if prob is not None and (self.best_goal_prob is None or prob > self.best_goal_prob):
            self.best_goal_prob = float(prob)
            self.best_goal_cov = np.array(P, dtype=float)
        elif prob is None and (self.best_goal_cov is None
                               or np.trace(P) < np.trace(self.best_goal_cov)):
            self.best_goal_cov = np.array(P, dtype=float)

    @property
    def tightest(self) -> list[dict]:
        """The recorded chance rejections closest to delta, tightest first."""
        return [d for _, _, d in sorted(self._tight, key=lambda t: (-t[0], t[1]))]


@dataclass
class Diagnosis:
    """Findings (most basic cause first) and at most two suggestions."""

    findings: list[dict] = field(default_factory=list)
    suggestions: list[str] = field(default_factory=list)
    points: list[tuple[float, float]] = field(default_factory=list, repr=False)
    points_total: int = 0

    @property
    def codes(self) -> list[str]:
        return [f["code"] for f in self.findings]

    def to_dict(self) -> dict:
        return {"findings": [dict(f) for f in self.findings],
                "suggestions": list(self.suggestions),
                "rejection_points": {"shown": len(self.points), "total": self.points_total}}

    def text(self, indent: str = "") -> str:
        lines = [f"{indent}- {f['text']}" for f in self.findings]
        lines += [f"{indent}try: {s}" for s in self.suggestions]
        return "\n".join(lines)


# -- helpers ----------------------------------------------------------------------------------
def _g(x: float) -> str:
    return f"{x:.3g}"


def _xy(pl, v: int) -> str:
    p = pl.graph.states[v][list(pl.model.position)]
    return "(" + ", ".join(f"{float(v):.2f}" for v in p) + ")"


def _bfs(adj: list[list[int]], src: int) -> dict[int, int]:
    """Predecessor map of the vertices reachable from ``src`` (src -> -1)."""
    pred = {src: -1}
    q = deque([src])
    while q:
        v = q.popleft()
        for w in adj[v]:
            if w not in pred:
                pred[w] = v
                q.append(w)
    return pred


def _radius(pl) -> dict:
    g = pl.graph
    n = max(len(g.states), 2)
    low = np.asarray(pl.problem.sample_low, float)
    high = np.asarray(pl.problem.sample_high, float)
    dims = np.flatnonzero(high > low)
    d = max(int(g.sampler.dim), 1)
    r_gamma = g.gamma * (math.log(n) / n) ** (1.0 / d)
    r = min(r_gamma, g.max_radius)
    w = g.nn.w[dims] if len(g.nn.w) == len(low) else np.ones(len(dims))
    box = (high - low)[dims] * w
    extent = float(box.max()) if box.size else 0.0
    vol = float(np.prod(box)) if box.size else 0.0
    ball = math.pi ** (d / 2) / math.gamma(d / 2 + 1)
    nv = len(g.states)
    # the radius that holds max_neighbors vertices on average (uniform samples)
    needed = ((g.neighbor_cap() * vol / (max(nv, 1) * ball)) ** (1.0 / d)) if vol > 0 else r
    expected = nv * ball * r ** d / vol if vol > 0 else float("inf")
    return {"radius": r, "binding": "max_radius" if g.max_radius <= r_gamma else "gamma",
            "r_gamma": r_gamma, "extent": extent, "needed": needed,
            "expected_neighbors": expected, "dim": d}


def _radius_text(rad: dict) -> str:
    pct = 100 * rad["radius"] / rad["extent"] if rad["extent"] else float("nan")
    return (f"near radius {_g(rad['radius'])} ({rad['binding']} binding) is {pct:.2g} % of "
            f"the sampling box's extent {_g(rad['extent'])}")


def _radius_suggestion(pl, rad: dict) -> str:
    need = max(rad["needed"], 1.5 * rad["radius"])
    g = pl.graph
    if rad["binding"] == "max_radius":
        return (f"planner.max_radius = {need:.2g} (now {_g(g.max_radius)}; about "
                f"{g.neighbor_cap()} neighbours (planner.max_neighbors) of the "
                f"{len(g.states)} vertices within it on average)")
    gamma = g.gamma * need / rad["r_gamma"]
    s = f"planner.gamma = {gamma:.3g} (now {_g(g.gamma)}; radius {_g(rad['radius'])} -> {need:.2g})"
    if g.max_radius < need:
        s += f" with planner.max_radius >= {need:.2g}"
    return s


def _nearest(pl, v: int) -> tuple[int | None, float]:
    g = pl.graph
    emb = np.array([g.nn._embed(s) for s in g.states])
    dist = np.linalg.norm(emb - emb[v], axis=1)
    dist[v] = np.inf
    if not np.isfinite(dist).any():
        return None, float("inf")
    u = int(np.argmin(dist))
    return u, float(dist[u])


def _why_not(pl, pairs) -> Counter:
    """Steer ``pairs`` again (deterministic) and count why they fail, without touching the
    run's counters."""
    g = pl.graph
    saved, calls = Counter(g.failures), g.connect_calls
    try:
        out = g.steer_many(pairs)
        reasons = g.failures - saved
    finally:
        g.failures, g.connect_calls = saved, calls
    ok = sum(1 for e in out if e is not None)
    if ok:
        reasons["connected"] += ok
    return reasons


def _reasons(c: Counter) -> str:
    return ", ".join(f"{k} {v}" for k, v in c.most_common()) or "none"


# -- the checks -------------------------------------------------------------------------------
def diagnose(pl) -> Diagnosis:
    """Findings on a planner after a run without a solution (see the module docstring).

    Never raises: a failure of the diagnosis itself is reported as a finding
    ``diagnosis_error`` (the run's result matters more than its explanation)."""
    try:
        return _diagnose(pl)
    except Exception as exc:  # noqa: BLE001 - see docstring
        return Diagnosis(findings=[{"code": "diagnosis_error",
                                    "text": f"no diagnosis: {type(exc).__name__}: {exc}"}])


def _diagnose(pl) -> Diagnosis:
    g, prob = pl.graph, pl.problem
    log: RejectionLog | None = pl.stats.log
    delta = float(pl.chance.delta)
    F: list[dict] = []
    S: list[tuple[int, str]] = []   # (priority, suggestion)

    if pl.stop_reason == "start_infeasible":
        F.append({"code": "start_infeasible", "probability": pl.start_prob, "delta": delta,
                  "text": f"the start belief itself violates the chance constraint: "
                          f"P(collision) = {_g(pl.start_prob)} >= delta = {_g(delta)}"})
        S.append((0, f"chance.delta > {_g(pl.start_prob)}, or a smaller start.cov, or move "
                     "start.state away from the obstacles"))
        return _finish(F, S, log)

    rad = _radius(pl)
    vs, vg = pl.v_start, pl.v_goal
    n_v = len(g.states)
    in_goal = [ge.source for ge in g.edges if ge.target == vg]

    for v, which in ((vs, "start"), (vg, "goal")):
        deg = len(g.out[v]) if which == "start" else len(in_goal)
        if deg:
            continue
        u, dist = _nearest(pl, v)
        near = [] if u is None else [int(w) for w in g.nn.within(g.states[v], np.inf)
                                     if w != v][:g.neighbor_cap()]
        pairs = ([(g.states[v], g.states[w]) for w in near] if which == "start"
                 else [(g.states[w], g.states[v]) for w in near])
        why = _why_not(pl, pairs) if pairs else Counter()
        edge = "out-edge" if which == "start" else "in-edge"
        text = (f"the {which} vertex has no {edge}: {_radius_text(rad)}; the nearest vertex "
                f"is {_g(dist)} away")
        if pairs:
            text += (f"; connecting {'from' if which == 'start' else 'to'} its {len(pairs)} "
                     f"nearest: {_reasons(why)}")
        F.append({"code": f"{which}_no_edge", "text": text, "radius": rad["radius"],
                  "extent": rad["extent"], "nearest_distance": dist,
                  "connect_reasons": dict(why)})
        if why.get("connected") and dist > rad["radius"]:
            S.append((1, _radius_suggestion(pl, rad)))
        elif pairs and not why.get("connected") and why.get("obstacle"):
            key = "start.state" if which == "start" else "goal.state"
            S.append((1, f"the {which} looks enclosed by environment.obstacles (the edges "
                         f"{'from' if which == 'start' else 'to'} its {len(pairs)} nearest "
                         f"vertices are all blocked); move {key} or open a gap"))
        elif not pairs:
            S.append((3, f"planner.max_samples = {2 * max(g.samples, 1)} (used {g.samples})"))

    if rad["expected_neighbors"] < 1.0 and n_v > 2:
        degree = len(g.edges) / n_v
        F.append({"code": "radius_too_small", "radius": rad["radius"],
                  "extent": rad["extent"], "edges_per_vertex": degree,
                  "expected_neighbors": rad["expected_neighbors"],
                  "text": f"{_radius_text(rad)}: it holds {rad['expected_neighbors']:.2g} "
                          f"other vertices on average, so almost only the edges to each "
                          f"sample's nearest vertex are made ({degree:.2g} edges per vertex; "
                          "the graph is nearly a tree)"})
        S.append((1, _radius_suggestion(pl, rad)))

    pred = _bfs([[g.edges[e].target for e in out] for out in g.out], vs)
    if vg not in pred:
        radj: list[list[int]] = [[] for _ in range(n_v)]
        for ge in g.edges:
            radj[ge.target].append(ge.source)
        back = _bfs(radj, vg)
        pos = list(pl.model.position)
        goal_xy = prob.goal.state[pos]
        start_xy = prob.x0[pos]
        reach = np.array(sorted(pred))
        dists = np.linalg.norm(np.array(g.states)[reach][:, pos] - goal_xy, axis=1)
        closest = int(reach[int(np.argmin(dists))])
        spread = max((float(np.linalg.norm(g.states[v][pos] - goal_xy)) for v in back),
                     default=0.0)
        s_spread = max((float(np.linalg.norm(g.states[v][pos] - start_xy)) for v in pred),
                       default=0.0)
        closest_txt = ("the start itself" if closest == vs else
                       f"#{closest} at {_xy(pl, closest)}")
        text = (f"no nominal path from the start to the goal: the start reaches {len(pred) - 1} "
                f"of {n_v} vertices (all within {s_spread:.2g} of it), the goal is reached from "
                f"{len(back) - 1} (all within {spread:.2g} of it; {len(in_goal)} in-edges); the "
                f"closest vertex the start reaches is {closest_txt}, {float(dists.min()):.2g} "
                f"from the goal; {g.failures.get('obstacle', 0)} edges were blocked by "
                "obstacles")
        F.append({"code": "no_nominal_path", "text": text, "reached_from_start": len(pred),
                  "reach_goal": len(back) - 1, "goal_in_edges": len(in_goal),
                  "closest_distance": float(dists.min()), "goal_component_radius": spread,
                  "obstacle_failures": g.failures.get("obstacle", 0)})
        sparse = "radius_too_small" in [f["code"] for f in F]
        for which, size, extent, key in (("start", len(pred) - 1, s_spread, "start.state"),
                                         ("goal", len(back) - 1, spread, "goal.state")):
            if not sparse and size and extent < 0.25 * rad["extent"] and n_v >= 30:
                S.append((2, f"the {which}'s component ({size} vertices within {extent:.2g} "
                             f"of it) never connects to the rest of the {n_v} vertices: the "
                             f"{which} looks enclosed by environment.obstacles; move {key} "
                             "or open a gap"))
        S.append((3, f"planner.max_samples = {2 * max(g.samples, 1)} (used {g.samples}) if "
                     "the way to the goal is a narrow passage"))
    else:
        _beliefs(pl, pred, log, delta, F, S)

    if g.failures:
        F.append({"code": "steering_failures", "failures": dict(g.failures),
                  "connect_calls": g.connect_calls,
                  "text": f"{sum(g.failures.values())} of {g.connect_calls} Connect/ObstacleFree "
                          f"attempts failed: {_reasons(g.failures)}"})
    budget = pl.sample_budget
    F.append({"code": "budget", "stop_reason": pl.stop_reason, "samples": g.samples,
              "sample_budget": budget, "elapsed_s": pl.elapsed(),
              "text": f"the run ended ({str(pl.stop_reason).replace('_', ' ')}) after "
                      f"{g.samples} samples (budget {budget if budget is not None else 'none'}), "
                      f"{pl.elapsed():.2f} s"})
    if pl.stop_reason == "time_limit":
        S.append((4, f"planner.time_limit = {2 * pl.elapsed():.3g} (the run was cut by time)"))
    elif budget is not None and g.samples >= budget:
        S.append((4, f"planner.max_samples = {2 * budget} (the sample budget {budget} "
                     "was used up)"))
    return _finish(F, S, log)


def _beliefs(pl, pred, log, delta, F, S) -> None:
    """A nominal path exists: what happened to the beliefs along it."""
    g, tree = pl.graph, pl.tree
    vg = pl.v_goal
    path = [vg]
    while pred[path[-1]] != -1:
        path.append(pred[path[-1]])
    path.reverse()
    reached = {nd.vertex for nd in tree.nodes}
    goal_nodes = sum(1 for nd in tree.nodes if nd.vertex == vg)
    last = max(i for i, v in enumerate(path) if v in reached)
    rej = pl.stats.rejected
    if goal_nodes:
        text = (f"a nominal path to the goal exists and {goal_nodes} beliefs reached the goal, "
                f"but none met the goal constraint ({rej.get('goal_constraint', 0)} rejected)")
        f = {"code": "goal_constraint", "goal_beliefs": goal_nodes,
             "rejected": rej.get("goal_constraint", 0)}
        gc = pl.goal_constraint
        if log is not None and log.best_goal_prob is not None:
            text += (f": the best probability of ending in the goal region was "
                     f"{_g(log.best_goal_prob)} against the required {_g(gc.probability)}")
            f.update(best_probability=log.best_goal_prob, required=gc.probability)
        elif log is not None and log.best_goal_cov is not None and gc.max_cov is not None:
            worst = float(np.linalg.eigvalsh(log.best_goal_cov - gc.max_cov)[-1])
            text += (f": the best final covariance exceeds goal.max_cov by {_g(worst)} "
                     "(largest eigenvalue of P - max_cov)")
            f.update(excess=worst)
        f["text"] = text
        F.append(f)
        S.append((2, "a looser goal (goal.probability / goal.max_cov / a larger goal.region), "
                     "or routes through an information region: more samples, "
                     f"planner.max_samples = {2 * max(g.samples, 1)}"))
    else:
        v = path[last]
        F.append({"code": "beliefs_rejected", "path_edges": len(path) - 1,
                  "beliefs_reached_vertices": len(reached), "vertices": len(g.states),
                  "furthest_on_path": last,
                  "text": f"a nominal path from the start to the goal exists ({len(path) - 1} "
                          f"edges, fewest hops) but no belief reached the goal: beliefs reached "
                          f"{len(reached)} of {len(g.states)} vertices; along that path they got "
                          f"to vertex #{v} at {_xy(pl, v)}, {len(path) - 1 - last} edges short "
                          "of the goal" + _next_edge(pl, path, last, log)})
    n_chance = rej.get("chance_constraint", 0)
    if n_chance:
        f = {"code": "chance_constraint", "rejected": n_chance, "delta": delta}
        text = f"{n_chance} propagations were rejected by the chance constraint"
        tight = log.tightest if log is not None else []
        if tight:
            t = tight[0]
            ge = g.edges[t["edge"]]
            text += (f"; the tightest rejected step had P(collision) = {_g(t['prob'])} against "
                     f"delta = {_g(delta)} ({t['prob'] / delta:.3g}x), at step {t['step']} of "
                     f"{t['steps']} of edge #{ge.source} -> #{ge.target} at "
                     "(" + ", ".join(f"{v:.2f}" for v in t["position"]) + ")")
            f.update(tightest_probability=t["prob"], tightest_position=t["position"],
                     tightest_step=t["step"], tightest_edge=t["edge"], tightest=tight)
            S.append((2, f"chance.delta = {_g(1.05 * t['prob'])} would accept the tightest "
                         f"rejected step (now {_g(delta)})"))
        f["text"] = text
        F.append(f)
        mc = pl.method.chance_params
        if pl.method.chance == "gaussian_bound":
            S.append((3, 'chance.method = "monte_carlo" (gaussian_bound is a conservative '
                         "Boole bound over the obstacles)"))
        elif pl.method.chance == "monte_carlo":
            samples = int(mc.get("samples", 1000))
            if delta * samples < 10:
                S.append((1, f"chance.samples = {int(math.ceil(10 / delta))}: with {samples} "
                             f"draws a single colliding draw is P = {_g(1 / samples)}, which "
                             f"cannot resolve delta = {_g(delta)} (or "
                             'chance.method = "gaussian_bound")'))
        if pl.problem.sensing_margin > 0:
            S.append((5, f"sensing.margin_sigma = {pl.problem.sensing_margin / 2:.2g} (now "
                         f"{_g(pl.problem.sensing_margin)}; trusts information regions closer "
                         "to their edge)"))
    n_dom = rej.get("dominated", 0)
    eps = float(pl.settings.epsilon)
    if n_dom:
        text = (f"{n_dom} beliefs were dropped as dominated by a belief at the same vertex "
                f"(planner.order = {pl.settings.order}, planner.epsilon = {_g(eps)})")
        if eps > 0 or pl.settings.order != "partial":
            S.append((6, f"planner.epsilon = {_g(eps / 10)} (now {_g(eps)}; the relaxed order "
                         "keeps fewer beliefs)"))
        F.append({"code": "dominance", "dominated": n_dom, "epsilon": eps, "text": text})
    n_nf = rej.get("non_finite_covariance", 0)
    if n_nf:
        F.append({"code": "non_finite", "rejected": n_nf,
                  "text": f"{n_nf} propagations produced non-finite or exploding covariances"})


def _next_edge(pl, path, last, log) -> str:
    """What the chance constraint did on the path's edge after the furthest vertex reached."""
    if log is None or last + 1 >= len(path):
        return ""
    a, b = path[last], path[last + 1]
    g = pl.graph
    for eid in g.out[a]:
        if g.edges[eid].target == b:
            rec = log.per_edge.get(eid)
            if rec:
                return (f"; its next edge #{a} -> #{b} was rejected {rec[0]} times by the "
                        f"chance constraint (least P(collision) {_g(rec[1])})")
            return f"; its next edge #{a} -> #{b} was never propagated without rejection"
    return ""


def _finish(F, S, log) -> Diagnosis:
    seen, sugg = set(), []
    for _, s in sorted(S, key=lambda t: t[0]):
        key = s.split(" ")[0]
        if key not in seen:
            seen.add(key)
            sugg.append(s)
    d = Diagnosis(findings=F, suggestions=sugg[:2])
    if log is not None:
        d.points = list(log.points)
        d.points_total = log.chance
    return d

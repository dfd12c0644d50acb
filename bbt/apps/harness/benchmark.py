"""The benchmark harness (after OMPL's ``tools::Benchmark``).

Planners are added by name (with optional constructor parameters and a label); a
:class:`Request` fixes the problem file, overrides, time limit, sample budget, stop mode and
seeds; :meth:`Benchmark.run` runs every ``(planner, seed)`` pair on an executor
(:mod:`bbt.apps.harness.executors`), calling the ``pre_run`` / ``post_run`` /
``on_failed`` callbacks, and returns the records (:mod:`bbt.apps.harness.records`).
Statistics come from :mod:`bbt.apps.harness.stats`.

With ``out``, each finished run is written at once to ``out/runs/{label}-seed{seed}.json``
and a run whose record exists with the same :func:`sweep_key` is loaded instead of rerun
(``force=True`` reruns); a failed run is written to ``{label}-seed{seed}.failed.json``
(with the reason) and is run again on the next resume.

    bench = Benchmark(Request("env1.toml", stop="first", seeds=range(5)), out="DIR")
    bench.add_planner("bbt")
    bench.add_planner("informed", params={"contour": "h"}, label="informed-h")
    result = bench.run(DaskExecutor(workers=4))
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from bbt.apps.harness import records as _records
from bbt.apps.harness import run as _run
from bbt.apps.harness.executors import SequentialExecutor
from bbt.base.errors import HarnessError

__all__ = ["Request", "PlannerSpec", "Benchmark", "BenchmarkResult", "sweep_key"]


@dataclass(frozen=True)
class PlannerSpec:
    """A planner of the benchmark: registry ``name``, constructor ``params``, ``label``."""

    name: str
    params: dict | None = None
    label: str | None = None

    @property
    def key(self) -> str:
        return self.label or self.name


@dataclass
class Request:
    """What every run of a benchmark does.

    ``config``: problem file (TOML; workers read it themselves, so with a remote scheduler
    it must exist at the same absolute path there); ``overrides``: ``KEY=VALUE`` strings;
    ``time_limit`` / ``max_samples``: budgets (``None``: the file's); ``stop``: ``"first"``,
    ``"time"`` or ``"exhaust"``; ``seeds``: the seeds (an int ``N`` means ``0..N-1``);
    ``profile``: record the engine's time shares and counters; ``horizon`` (with
    ``profile``): end a run once it is solved and ``horizon`` seconds have passed (the time
    limit then bounds the unsolved runs).
    """

    config: str | Path
    overrides: Sequence[str] = ()
    time_limit: float | None = None
    max_samples: int | None = None
    stop: str = "time"
    seeds: Sequence[int] | int = 5
    profile: bool = False
    horizon: float | None = None

    def __post_init__(self) -> None:
        self.config = str(Path(self.config).resolve())
        self.overrides = tuple(self.overrides or ())
        if isinstance(self.seeds, int):
            self.seeds = tuple(range(self.seeds))
        else:
            self.seeds = tuple(int(s) for s in self.seeds)

    def key(self, spec: PlannerSpec | None = None) -> dict:
        """The identity of the settings a record was made with (see :func:`sweep_key`)."""
        k = sweep_key(self.config, self.overrides, self.time_limit, self.max_samples,
                      self.stop)
        if spec is not None and spec.params:
            k["params"] = dict(spec.params)
        if spec is not None and spec.label and spec.label != spec.name:
            k["planner_name"] = spec.name
        if self.profile:
            k["profile"] = True
            k["horizon"] = self.horizon
        return k


def sweep_key(config_path: str | Path, overrides: Sequence[str] | None,
              time_limit: float | None, max_samples: int | None, stop: str) -> dict:
    """The identity of a sweep's settings, stored in every record under ``key``.

    A saved run is reused only when its key equals the current one: same problem-file
    content (SHA-256 of its bytes), same overrides (in order), same time limit, sample
    budget and stop mode.
    """
    try:
        digest = hashlib.sha256(Path(config_path).read_bytes()).hexdigest()
    except OSError:
        digest = None
    return {
        "config_sha256": digest,
        "overrides": list(overrides or []),
        "time_limit": None if time_limit is None else float(time_limit),
        "max_samples": None if max_samples is None else int(max_samples),
        "stop": stop,
    }


@dataclass
class BenchmarkResult:
    """``records``: finished runs (planner order, then seed); ``ran`` / ``loaded``:
    ``(label, seed)`` pairs run now / loaded; ``failed``: ``(label, seed) -> reason``;
    ``failed_records``: their records; ``interrupted``: Ctrl-C stopped the sweep."""

    records: list[dict]
    ran: list[tuple[str, int]] = field(default_factory=list)
    loaded: list[tuple[str, int]] = field(default_factory=list)
    failed: dict = field(default_factory=dict)
    failed_records: list[dict] = field(default_factory=list)
    interrupted: bool = False
    pairs: list[tuple[str, int]] = field(default_factory=list)


class Benchmark:
    """Planners x seeds of one :class:`Request`, resumable when ``out`` is given."""

    def __init__(self, request: Request, out: str | Path | None = None, *,
                 force: bool = False) -> None:
        self.request = request
        self.out = None if out is None else Path(out)
        self.force = force
        self.planners: list[PlannerSpec] = []
        self.pre_run: list[Callable] = []     # f(spec, seed) before a run starts / is sent
        self.post_run: list[Callable] = []    # f(record) once a run is finished and saved
        self.on_failed: list[Callable] = []   # f(spec, seed, reason)
        self.on_loaded: list[Callable] = []   # f(record) for a run loaded from ``out``
        self.on_plan: Callable | None = None  # f(spec, seed, PlanResult), in-process only

    def add_planner(self, name: str, params: dict | None = None,
                    label: str | None = None) -> PlannerSpec:
        spec = PlannerSpec(name, dict(params) if params else None, label)
        if any(p.key == spec.key for p in self.planners):
            raise HarnessError(f"duplicate planner label {spec.key!r}")
        self.planners.append(spec)
        return spec

    # -- bookkeeping --------------------------------------------------------------------
    def _path(self, spec: PlannerSpec, seed: int, failed: bool = False) -> Path:
        return self.out / "runs" / _records.run_filename(spec.key, seed, failed)

    def _load(self, spec: PlannerSpec, seed: int) -> dict | None:
        rec = _records.load(self._path(spec, seed))
        if rec is None or rec.get("key") != self.request.key(spec) or \
                rec.get("planner") != spec.key or rec.get("seed") != seed:
            return None
        return rec

    # -- running ------------------------------------------------------------------------
    def run(self, executor=None) -> BenchmarkResult:
        """Run every missing ``(planner, seed)`` pair on ``executor`` (default: in process).

        Pairs are interleaved per seed (seed-major) so that machine noise spreads over the
        planners.  ``KeyboardInterrupt`` ends the sweep; the finished runs are kept and
        ``interrupted`` is set.
        """
        executor = executor or SequentialExecutor()
        req = self.request
        specs = {p.key: p for p in self.planners}
        pairs = [(p.key, s) for s in req.seeds for p in self.planners]
        done: dict = {}
        loaded: list = []
        if self.out is not None:
            (self.out / "runs").mkdir(parents=True, exist_ok=True)
            if not self.force:
                for k, s in pairs:
                    rec = self._load(specs[k], s)
                    if rec is not None:
                        done[(k, s)] = rec
                        loaded.append((k, s))
                        for f in self.on_loaded:
                            f(rec)
        res = BenchmarkResult(records=[], loaded=loaded, pairs=pairs)

        def on_result(tag, rec):
            rec = dict(rec)
            rec["key"] = req.key(specs[tag[0]])
            rec["config"] = req.config
            if self.out is not None:
                _records.save(self._path(specs[tag[0]], tag[1]), rec)
            done[tag] = rec
            res.ran.append(tag)
            for f in self.post_run:
                f(rec)

        def on_error(tag, reason, attempts):
            rec = _records.failed_record(tag[0], tag[1], reason, attempts)
            rec["key"] = req.key(specs[tag[0]])
            if self.out is not None:
                _records.save(self._path(specs[tag[0]], tag[1], failed=True), rec)
            res.failed[tag] = reason
            res.failed_records.append(rec)
            for f in self.on_failed:
                f(specs[tag[0]], tag[1], reason)

        tasks = []
        for tag in pairs:
            if tag in done:
                continue
            spec, seed = specs[tag[0]], tag[1]
            args = (req, spec, seed)
            if getattr(executor, "in_process", False) and self.on_plan is not None:
                args = (*args, lambda result, spec=spec, seed=seed, hook=self.on_plan:
                        hook(spec, seed, result))
            tasks.append((tag, args))

        runner = _run.run_one          # looked up at call time (tests replace it)

        def fn(*args):
            return runner(*args)

        def announced():
            for tag, args in tasks:
                for f in self.pre_run:
                    f(specs[tag[0]], tag[1])
                yield tag, args

        if not getattr(executor, "in_process", False):
            fn = runner                # must be picklable for the workers
        try:
            executor.map(fn, announced() if executor.in_process else list(announced()),
                         on_result, on_error)
        except KeyboardInterrupt:
            res.interrupted = True
        order = [p.key for p in self.planners]
        res.records = [done[t] for t in sorted(done, key=lambda t: (order.index(t[0]), t[1]))]
        return res

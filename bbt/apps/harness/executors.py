"""Executors of a benchmark: where its runs execute.  Same interface for both:

``executor.map(fn, tasks, on_result, on_error)`` calls ``fn(*args)`` for every
``(tag, args)`` of ``tasks``, and reports each outcome the moment it is known:
``on_result(tag, record)`` or ``on_error(tag, reason, attempts)``.  ``KeyboardInterrupt``
cancels what is pending and propagates.

* :class:`SequentialExecutor` -- in this process, one run after the other
  (``in_process = True``: the benchmark may pass in-process hooks to ``fn``).
* :class:`DaskExecutor` -- on a local cluster of ``workers`` single-threaded worker
  processes, or an existing cluster given by its scheduler address.  A run whose worker dies
  (``KilledWorker``, lost connection) is resubmitted up to ``retries`` times (default once),
  then reported as failed with the reason; the sweep goes on.  On a local cluster the
  scheduler gives up on a task at its first worker death (``allowed-failures = 0``) so that
  the resubmission here is the one retry policy, and sends a run to a worker only when the
  worker is free (``worker-saturation = 1``), so that a worker's death fails only the run
  it was running; an existing scheduler keeps its own settings (it retries on its own
  first, and may charge a death to runs queued on that worker).
"""

from __future__ import annotations

import contextlib
import logging
import os

from bbt.base.errors import HarnessError

__all__ = ["ExecutorError", "SequentialExecutor", "DaskExecutor"]


class ExecutorError(HarnessError):
    """The executor cannot be used (e.g. the scheduler is unreachable)."""


def _reason(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


class SequentialExecutor:
    """Every run in this process, in order."""

    in_process = True

    def map(self, fn, tasks, on_result, on_error) -> None:
        for tag, args in tasks:
            try:
                rec = fn(*args)
            except KeyboardInterrupt:
                raise
            except Exception as exc:  # noqa: BLE001 - one failed run must not lose the sweep
                on_error(tag, _reason(exc), 1)
                continue
            on_result(tag, rec)


def _ignore_sigint() -> None:
    """Run on local workers: Ctrl-C is handled by the sweep, which closes the cluster."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _worker_lost(exc: BaseException) -> bool:
    from distributed.comm import CommClosedError
    from distributed.scheduler import KilledWorker

    return isinstance(exc, KilledWorker | CommClosedError)


class DaskExecutor:
    """Runs on a Dask cluster: a local one of ``workers`` processes, or ``scheduler``.

    ``on_client(client)``, if given, is called once the client is connected (tests use it to
    find the workers' pids).
    """

    in_process = False

    def __init__(self, workers: int | None = None, scheduler: str | None = None, *,
                 retries: int = 1, on_client=None) -> None:
        if workers is not None and scheduler is not None:
            raise ExecutorError("--workers and --scheduler are mutually exclusive")
        self.workers = workers
        self.scheduler = scheduler
        self.retries = int(retries)
        self.on_client = on_client

    @contextlib.contextmanager
    def _client(self):
        import dask
        import distributed

        with contextlib.ExitStack() as stack:
            if self.scheduler is not None:
                try:
                    client = stack.enter_context(distributed.Client(self.scheduler,
                                                                    timeout="10s"))
                except (OSError, TimeoutError) as exc:
                    raise ExecutorError(f"--scheduler {self.scheduler}: cannot connect: "
                                        f"{exc}") from None
            else:
                # a task is sent to a worker only when that worker is free
                # (saturation 1), so a dead worker takes down only the run it was running
                with dask.config.set({"distributed.scheduler.allowed-failures": 0,
                                      "distributed.scheduler.worker-saturation": 1.0}):
                    cluster = stack.enter_context(distributed.LocalCluster(
                        n_workers=self.workers, threads_per_worker=1, processes=True,
                        dashboard_address=None, silence_logs=logging.CRITICAL,
                        env={"OPENBLAS_NUM_THREADS": "1"}))
                client = stack.enter_context(distributed.Client(cluster))
                with contextlib.suppress(Exception):
                    client.run(_ignore_sigint)
            yield client

    def map(self, fn, tasks, on_result, on_error) -> None:
        from distributed import as_completed

        with self._client() as client:
            if self.on_client is not None:
                self.on_client(client)
            futures: dict = {}
            attempts: dict = {}

            def submit(tag, args):
                attempts[tag] = attempts.get(tag, 0) + 1
                fut = client.submit(fn, *args, pure=False,
                                    key=f"bbt-run-{tag[0]}-seed{tag[1]}-{os.urandom(4).hex()}")
                futures[fut] = (tag, args)
                return fut

            ac = as_completed([submit(tag, args) for tag, args in tasks])
            try:
                for fut in ac:
                    tag, args = futures.pop(fut)
                    try:
                        rec = fut.result()
                    except Exception as exc:  # noqa: BLE001
                        if _worker_lost(exc) and attempts[tag] <= self.retries:
                            ac.add(submit(tag, args))
                            continue
                        on_error(tag, _reason(exc), attempts[tag])
                        continue
                    on_result(tag, rec)
            finally:
                if futures:
                    with contextlib.suppress(Exception):
                        client.cancel(list(futures))

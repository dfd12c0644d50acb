import os

import numpy as np
import pytest

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _stopping_loop_counts(hit, start, limit):
    """The Monte Carlo kernels' oracle: per row ``s`` of the boolean ``hit`` (S, N), a loop
    over ``i = start[s]..N-1`` that stops at the ``limit[s]``-th hit; ``(hits, tested)``."""
    S, N = hit.shape
    hits, tested = np.zeros(S, np.int64), np.zeros(S, np.int64)
    for s in range(S):
        for i in range(start[s], N):
            tested[s] += 1
            if hit[s, i]:
                hits[s] += 1
                if hits[s] >= limit[s]:
                    break
    return hits, tested


@pytest.fixture
def stopping_loop_counts():
    """:func:`_stopping_loop_counts`, for the tests of the blocked Monte Carlo kernels."""
    return _stopping_loop_counts


def pytest_sessionstart(session):
    """Compile (or load) the Numba kernels before any test captures output: on a fresh
    machine the first warm-up prints its one-line notice and takes about a minute, which must
    not land in a test that checks what the CLI writes to stderr."""
    from bbt.engine import kernels

    kernels.warm_up()

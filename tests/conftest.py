import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def pytest_sessionstart(session):
    """Compile (or load) the Numba kernels before any test captures output: on a fresh
    machine the first warm-up prints its one-line notice and takes 30-40 s, which must
    not land in a test that checks what the CLI writes to stderr."""
    from bbt.engine import kernels

    kernels.warm_up()

"""One numerical (BLAS / OpenMP) thread per trackforce process.

The estimator's dense algebra is small (a few hundred unknowns at most), and
OpenBLAS's thread pool costs more than it gains there: on the 30 km bench the
held-back stream took 50 s CPU with two BLAS threads against 6.9 s with one
(docs/accuracy-log.md "The held-back stream made cheaper").  The command line
therefore starts with one thread, and the campaign runner gives each worker
process one (as distributed's nanny does).  A variable the user set is kept,
so ``OPENBLAS_NUM_THREADS=8 trackforce ...`` still has eight.

The variables take effect only if set before numpy is first imported: hence
the entry point :func:`main`, which sets them and only then imports the CLI.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

#: what distributed's nanny sets in every worker it starts (distributed.nanny.pre-spawn-environ)
ONE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def set_one_thread() -> None:
    """:data:`ONE_THREAD_ENV` in this process's environment, a variable already set kept."""
    for k, v in ONE_THREAD_ENV.items():
        os.environ.setdefault(k, v)


@contextlib.contextmanager
def one_thread_env() -> Iterator[None]:
    """:data:`ONE_THREAD_ENV` for the processes started in the body (a variable the user
    set is kept), the environment restored after."""
    saved = {k: os.environ.get(k) for k in ONE_THREAD_ENV}
    set_one_thread()
    try:
        yield
    finally:
        for k, old in saved.items():
            if old is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = old


def main() -> None:
    """The ``trackforce`` console script: one numerical thread, then the CLI."""
    set_one_thread()
    from trackforce.cli import app

    app()

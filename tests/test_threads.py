"""The ``trackforce`` command runs numpy with one BLAS thread (trackforce/threads.py):
the estimator's small dense algebra is slower with OpenBLAS's pool than without."""

from __future__ import annotations

import os
import subprocess
import sys
from importlib.metadata import entry_points

import pytest

# threads of a process that imported numpy and ran one product, counted by the kernel
_COUNT = "import os, numpy as np; a = np.ones((300, 300)); a @ a; print(len(os.listdir('/proc/self/task')))"


def _threads(prelude: str, **env: str) -> int:
    clean = {
        k: v
        for k, v in os.environ.items()
        if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
    }
    out = subprocess.run(
        [sys.executable, "-c", prelude + _COUNT],
        env={**clean, **env},
        capture_output=True,
        text=True,
        check=True,
    )
    return int(out.stdout.strip())


def test_console_script_is_the_one_thread_entry_point() -> None:
    (script,) = [e for e in entry_points(group="console_scripts") if e.name == "trackforce"]
    assert script.value == "trackforce.threads:main"


def test_importing_the_entry_module_does_not_load_numpy_before_the_threads_are_set() -> None:
    out = subprocess.run(
        [sys.executable, "-c", "import sys, trackforce.threads; print('numpy' in sys.modules)"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.strip() == "False"


@pytest.mark.skipif(
    not os.path.isdir("/proc/self/task") or (os.cpu_count() or 1) < 2, reason="needs Linux /proc and 2 cores"
)
def test_entry_point_leaves_numpy_one_blas_thread_and_keeps_the_users_setting() -> None:
    entry = "import trackforce.threads as t; t.set_one_thread(); "
    one = _threads("", OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    two = _threads("", OPENBLAS_NUM_THREADS="2", OMP_NUM_THREADS="2")
    assert two > one  # the count sees BLAS threads: the check below can fail
    assert _threads(entry) == one
    assert _threads(entry, OPENBLAS_NUM_THREADS="2", OMP_NUM_THREADS="2") == two

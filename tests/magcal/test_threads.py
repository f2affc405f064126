"""BLAS threads are limited while a fit runs and only then; importing magcal changes nothing."""

import os
import subprocess
import sys

import numpy as np
import scipy.linalg  # noqa: F401  (its own BLAS is loaded before the tests count threads)
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

from magcal.threads import USER_THREAD_VARIABLES, single_threaded_blas


def blas_threads() -> set[int]:
    return {lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"}


@pytest.fixture
def no_user_choice(monkeypatch):
    for name in USER_THREAD_VARIABLES:
        monkeypatch.delenv(name, raising=False)


def test_one_thread_inside_and_the_caller_setting_after(no_user_choice):
    with threadpool_limits(limits=2, user_api="blas"):
        assert blas_threads() == {2}
        with single_threaded_blas():
            assert blas_threads() == {1}
        assert blas_threads() == {2}


def test_as_a_decorator(no_user_choice):
    @single_threaded_blas()
    def solve(a, b):
        return blas_threads(), np.linalg.lstsq(a, b, rcond=None)[0]

    with threadpool_limits(limits=2, user_api="blas"):
        inside, x = solve(np.eye(3), np.ones(3))
        assert inside == {1} and np.allclose(x, 1.0)
        assert blas_threads() == {2}


def test_a_thread_count_the_user_set_is_left_alone(monkeypatch):
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    with threadpool_limits(limits=2, user_api="blas"):
        with single_threaded_blas():
            assert blas_threads() == {2}


def test_importing_magcal_sets_no_thread_variable_and_loads_neither_numpy_nor_the_metadata_reader():
    env = {k: v for k, v in os.environ.items() if k not in USER_THREAD_VARIABLES}
    code = ("import os, sys, magcal, magcal.threads; "
            "print(sorted(k for k in os.environ if k.endswith('_THREADS')), 'numpy' in sys.modules, "
            "'importlib.metadata' in sys.modules, magcal.__version__ != '0+unknown')")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split() == ["[]", "False", "False", "True"]

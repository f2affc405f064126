"""How many threads the linear algebra under a fit may use.

The fits solve many small, tall least-squares problems; a threaded BLAS only adds contention on them (a joint fit
took 1-4 s instead of 0.15 s on a shared 2-core machine). The limit holds only while a fit runs, so a program that
imports magcal keeps its own BLAS settings everywhere else, and a thread count the user set in the environment is
left alone.
"""

import contextlib
import os
import sys

from threadpoolctl import threadpool_limits

# A user who sets any of these has chosen a thread count; magcal does not override it.
USER_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
                         "VECLIB_MAXIMUM_THREADS")


def user_chose_threads() -> bool:
    """True when the environment already sets a BLAS or OpenMP thread count."""
    return any(os.environ.get(name) for name in USER_THREAD_VARIABLES)


@contextlib.contextmanager
def single_threaded_blas():
    """BLAS and OpenMP run one thread inside the block (or the decorated function), as before outside it.

    threadpoolctl can limit only the libraries already loaded, and scipy's wheels bring a BLAS of their own besides
    numpy's, so numpy is loaded first, and scipy's BLAS too when scipy is in use already. The fits themselves do not
    import scipy (magcal.fit.lsq says why), and loading it here would cost `magcal fit` half a second.
    """
    if user_chose_threads():
        yield
        return
    import numpy  # noqa: F401

    if "scipy" in sys.modules:
        import scipy.linalg  # noqa: F401

    with threadpool_limits(limits=1):
        yield

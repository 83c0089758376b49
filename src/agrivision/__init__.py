"""agrivision: perception for agricultural robots.

Four systems on one core (see ``docs/architecture.md``):

* ``agrivision.rows``: robot-supervised crop-row labels and guidance (Bakken et al.) and
  NIR + depth crop-line identification (Halmetschlager et al.);
* ``agrivision.mapping``: 3-D semantic greenhouse maps (Matsuzaki et al.);
* ``agrivision.stalks``: stalk count and width from stereo (StalkNet, Baweja et al.);
* ``agrivision.geometry`` and ``agrivision.io``: the shared geometry and real robot formats.
"""

import os

__version__ = "0.1.0"

#: Environment variable: BLAS threads for numpy / scipy (default 1; "keep" leaves them alone).
BLAS_THREADS_ENV = "AGRIVISION_BLAS_THREADS"


def _limit_blas_threads() -> None:
    """One BLAS thread unless the user chose otherwise.

    agrivision's arrays are tall and skinny (``(N, 3) @ (3, 3)`` point transforms, 300k rows
    per frame). OpenBLAS splits those over threads whose wake-up costs more than the product:
    on a 2-core machine ``(307200, 3) @ (3, 3)`` took 40-80 ms threaded and 2-3 ms on one
    thread, and the threads also steal the cores Open3D's ray casts run on. BLAS libraries
    loaded later (scipy's) read ``OPENBLAS_NUM_THREADS``; those already loaded are limited
    through threadpoolctl. An explicit ``OPENBLAS_NUM_THREADS`` / ``OMP_NUM_THREADS`` or
    ``AGRIVISION_BLAS_THREADS`` wins.
    """
    wanted = os.environ.get(BLAS_THREADS_ENV, "1")
    if wanted == "keep" or "OPENBLAS_NUM_THREADS" in os.environ or "OMP_NUM_THREADS" in os.environ:
        return
    os.environ["OPENBLAS_NUM_THREADS"] = wanted
    import numpy  # noqa: F401 -- its BLAS must be loaded for threadpoolctl to limit it
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=int(wanted), user_api="blas")


_limit_blas_threads()

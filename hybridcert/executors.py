"""Where a batch of independent runs executes: a local process pool, or a Dask cluster (``--scheduler ADDRESS``).

The Monte Carlo (:mod:`hybridcert.certificates.verification.montecarlo`) and the replay of a fleet of logs
(:mod:`hybridcert.fleet`) both submit picklable calls to a :class:`concurrent.futures.Executor` made here and
collect them with :func:`concurrent.futures.as_completed`. Like :mod:`hybridcert.base`, this module imports
nothing of ours and only the standard library at import time; ``distributed`` (the optional ``dask`` extra) is
imported when a cluster is asked for.
"""

from __future__ import annotations

import os
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from typing import Any

from hybridcert.base import HybridcertInputError

DASK_EXTRA = "pip install 'hybridcert[dask]'"
"""What to install for a Dask cluster (named in the error when ``distributed`` is missing)."""


class DaskExecutor(Executor):
    """``Client(address).get_executor(pure=False)``, whose ``shutdown`` also closes the client.

    Parameters
    ----------
    address : str
        The scheduler's address (``tcp://host:8786``, or the ``inproc://`` address of an in-process
        ``LocalCluster``).

    Raises
    ------
    HybridcertInputError
        ``distributed`` is not installed, or no scheduler answers at ``address`` (one line naming it).
    """

    def __init__(self, address: str):
        try:
            from distributed import Client  # optional: only when a cluster is asked for
        except ImportError:
            raise HybridcertInputError(f"--scheduler {address}: a Dask cluster needs dask.distributed, which is not "
                                       f"installed ({DASK_EXTRA})") from None
        try:
            self._client = Client(address)
        except (OSError, TimeoutError, ValueError) as err:
            reason = " ".join(str(err).split()) or err.__class__.__name__
            raise HybridcertInputError(f"--scheduler {address}: cannot connect to a Dask scheduler ({reason})"
                                       ) from None
        self._executor = self._client.get_executor(pure=False)  # every call runs (no tokenising of its arguments)
        self.address = address

    def submit(self, fn: Any, /, *args: Any, **kwargs: Any) -> Future:
        return self._executor.submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._executor.shutdown(wait=wait)
        self._client.close()


def check_workers(workers: int | None) -> None:
    """``--workers`` must be an integer >= 1 (None: all cores); else a one-line input error."""
    if workers is not None and workers < 1:
        raise HybridcertInputError(f"--workers must be an integer >= 1 (got {workers})")


def default_executor(workers: int | None = None, scheduler: str | None = None) -> Executor:
    """A process pool of ``workers`` processes (default: one per core), or a Dask cluster's executor when
    ``scheduler`` is an address.

    Raises
    ------
    HybridcertInputError
        ``workers`` < 1, or the cluster cannot be reached (:class:`DaskExecutor`).
    """
    check_workers(workers)
    if scheduler:
        return DaskExecutor(scheduler)
    return ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1)


def describe_executor(workers: int | None = None, scheduler: str | None = None) -> str:
    """A few words on :func:`default_executor`'s choice, for summaries (``process pool (2 workers)``)."""
    if scheduler:
        return f"dask at {scheduler}"
    return f"process pool ({workers or os.cpu_count() or 1} workers)"

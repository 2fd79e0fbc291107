"""``nfdrive bench nav --scheduler tcp://HOST:PORT``: the runs on a Dask distributed cluster.

Dask distributed (the optional extra ``cluster``) takes a plain function and its arguments,
pickles them to the workers and hands the results back as they finish: exactly what the local
process pool does, so a run is the same :func:`~nfdrive.navbench.runner.run_job` here and
there and the results file is the same. Each worker needs nfdrive installed (the same version)
and the arena and robot files at the same paths as on the submitting machine (a shared folder,
or the same checkout); generated worlds (``generated:N:SEED``) need no file at all.

Why Dask rather than Ray: its client is a :class:`concurrent.futures.Executor`
(``Client.get_executor``), so the runner keeps the one loop it has for the local process pool;
it is pure Python from PyPI (Ray ships large native wheels with its own object store, raylet and
GCS processes, heavy on a two-core machine); and a test cluster is one ``LocalCluster`` bound to
127.0.0.1 with the dashboard off.
"""

from __future__ import annotations

import concurrent.futures

from nfdrive.closing import Closing
from nfdrive.errors import ConfigError

#: How long to wait for the scheduler to answer before giving up (s).
CONNECT_TIMEOUT_S = 10.0


class Cluster(Closing):
    """A connection to a Dask scheduler; a context manager.

    ConfigError when Dask is missing or the scheduler cannot be reached.
    """

    def __init__(self, address: str) -> None:
        try:
            from distributed import Client
        except ImportError:
            raise ConfigError(
                "--scheduler: needs Dask distributed (pip install 'nfdrive[cluster]')"
            ) from None
        self.address = address
        try:
            self._client = Client(address, timeout=f"{CONNECT_TIMEOUT_S}s", set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError(
                f"--scheduler: {address}: cannot reach the scheduler: {exc}"
            ) from None

    @property
    def workers(self) -> int:
        """Worker threads of the cluster now (runs that go at once)."""
        return sum(self._client.nthreads().values())

    def executor(self) -> concurrent.futures.Executor:
        """A :class:`concurrent.futures.Executor` on the cluster (each submission a new task,
        never taken from the cache: a run is not a pure function of its job's pickle, its
        files are read where it runs)."""
        executor: concurrent.futures.Executor = self._client.get_executor(pure=False)
        return executor

    def close(self) -> None:
        """Disconnect (the cluster keeps running); idempotent."""
        self._client.close()

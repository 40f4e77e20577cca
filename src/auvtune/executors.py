"""Where the chunks of a search run: in this process, or on a dask.distributed cluster.

An executor has ``slots`` (how many chunks to keep in flight), ``submit(fn,
*args)`` returning a handle, ``next_done(pending)`` returning the next finished
``(handle, result)``, and ``close()``. The driver (:func:`auvtune.search.run_study`)
claims chunks, submits them, and writes each result to the store itself as it
arrives, so only the driver ever touches the database: workers need neither the
file nor a lock.

* :class:`LocalExecutor` evaluates a chunk when it is submitted. The numba
  kernels already run the candidates of a chunk in parallel over all cores,
  so one chunk in flight keeps the machine busy.
* :class:`DaskExecutor` sends chunks to a cluster (``--executor dask
  --scheduler ADDRESS``) and streams results back with ``as_completed``.
  Each candidate is simulated independently, so results do not depend on
  how the grid was cut or where a chunk ran.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import functools
import hashlib
import itertools
import re
import threading
import uuid
from pathlib import Path

from ._version import __version__
from .validation import Integer, Options, Real, String, check, invalid

#: What :func:`make_executor` and :class:`DaskExecutor` accept, as the command line names it.
OPTIONS = {
    "--executor": Options("local", "dask", desc="local or dask"),
    "--scheduler": String(nonempty=True, desc="ADDRESS (e.g. tcp://host:8786)"),
    "inflight": [None, Integer(lo=1)],
    "timeout": Real(lo=0.0, closed="neither", unit="s"),
}


class LocalExecutor:
    """Evaluate chunks in this process, one at a time."""

    name = "local"
    slots = 1

    def __init__(self):
        self._ids = itertools.count()
        self._done: dict[int, object] = {}

    def submit(self, fn, *args):
        h = next(self._ids)
        self._done[h] = fn(*args)
        return h

    def next_done(self, pending):
        h = next(iter(pending))
        return h, self._done.pop(h)

    def close(self) -> None:
        self._done.clear()


class DaskExecutor:
    """Evaluate chunks on a dask.distributed cluster.

    Parameters
    ----------
    address : str, optional
        Scheduler address (``tcp://host:8786``); ignored when ``client`` is given.
    client : distributed.Client, optional
        An existing client (e.g. on a ``LocalCluster``); it is not closed.
    inflight : int, optional
        Chunks kept in flight (default: two per worker thread, so a worker
        never waits for the driver to write).
    timeout : float
        Seconds to wait for the scheduler to answer.
    notice : callable, optional
        Called with a line of text when the scheduler has no worker yet.
    """

    name = "dask"

    def __init__(
        self,
        address: str | None = None,
        client=None,
        inflight: int | None = None,
        timeout: float = 10.0,
        notice=None,
    ):
        from distributed import Client, as_completed

        check("inflight", inflight, OPTIONS["inflight"])
        check("timeout", timeout, OPTIONS["timeout"])
        self._own = client is None
        if client is None:
            if address is None:
                raise invalid(
                    "--scheduler", address, "ADDRESS (e.g. tcp://host:8786) with --executor dask"
                )
            check("--scheduler", address, OPTIONS["--scheduler"])
            client = _connect(Client, address, timeout)
        self.address = address if address is not None else str(client.scheduler.address)
        self.client = client
        if not client.nthreads() and notice is not None:
            # its chunks wait on the scheduler until a worker joins (an adaptive cluster starts
            # them for queued work, a batch system later): not an error, but worth a word
            notice(
                f"the dask scheduler at {self.address} has no worker yet: the chunks wait "
                f"there until one joins (`dask worker {self.address}` starts one)"
            )
        threads = sum(client.nthreads().values()) or 1
        self.slots = inflight or 2 * threads
        self._ac = as_completed()

    def submit(self, fn, *args):
        # the worker checks that it runs the driver's code before it evaluates anything
        fut = self.client.submit(
            _same_version,
            code_identity(),
            fn,
            *args,
            key=f"auvtune-{getattr(fn, '__name__', 'task')}-{uuid.uuid4().hex}",
        )
        self._ac.add(fut)
        return fut

    def next_done(self, pending):
        fut = next(self._ac)
        try:
            return fut, fut.result()
        except concurrent.futures.CancelledError as exc:  # the scheduler went away
            why = re.search(r"reason: ([\w-]+)", str(exc))
            raise invalid(
                "--scheduler",
                self.address,
                "a dask scheduler that stays up for the run (its work was cancelled"
                + (f": {why[1]}" if why else "")
                + "; the chunks finished before are kept: run the same command to resume)",
            ) from None

    def close(self) -> None:
        if self._own:
            # closed in the run's finally clause, where the scheduler may be gone (the run's
            # error says so in one line): a client that fails to close must not replace it
            with contextlib.suppress(OSError):
                self.client.close()


def _connect(Client, address: str, timeout: float):
    """A client of the scheduler at ``address``, or a one-line refusal within ``timeout``
    (and a few seconds): a server that is no dask scheduler may accept the connection and
    never answer, and distributed's own timeout does not cover that."""
    out: dict = {}

    def connect():
        try:
            client = Client(address, timeout=timeout)
        except BaseException as exc:  # any failure here is the address's, in one line
            out["error"] = exc
            return
        out["client"] = client
        if out.get("given up"):  # it answered after the refusal: nobody owns this client
            client.close()

    t = threading.Thread(target=connect, name="auvtune-dask-connect", daemon=True)
    t.start()
    t.join(timeout + 5.0)
    if t.is_alive():
        out["given up"] = True
        raise invalid(
            "--scheduler",
            address,
            f"the address of a running dask scheduler (nothing answered as one within "
            f"{timeout + 5.0:g} s; the dashboard's port, 8787 by default, is not the "
            "scheduler's, 8786 by default)",
        )
    if "error" in out:
        exc = out["error"]
        if isinstance(exc, KeyboardInterrupt):  # pragma: no cover - the main thread gets it
            raise exc
        what = f"{type(exc).__name__}: {exc}" if not isinstance(exc, OSError) else str(exc)
        raise invalid(
            "--scheduler",
            address,
            f"the address of a running dask scheduler (cannot connect: {what})",
        ) from None
    return out["client"]


def code_identity(root: str | Path | None = None) -> str:
    """auvtune's version and a digest of the code and data it runs (every ``.py``,
    ``.toml`` and ``.csv`` file of the package, ``root`` by default its folder): two
    installations agree only if every file does, whatever the version string says."""
    return _installed_identity() if root is None else _identity(Path(root))


@functools.cache
def _installed_identity() -> str:
    # read once per process: the files a process imported do not change under it
    return _identity(Path(__file__).parent)


def _identity(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(
        q for q in root.rglob("*") if q.suffix in (".py", ".toml", ".csv") and q.is_file()
    ):
        h.update(p.relative_to(root).as_posix().encode() + b"\0")
        h.update(p.read_bytes())
    return f"{__version__}+{h.hexdigest()[:12]}"


def _same_version(identity: str, fn, *args):
    """``fn(*args)`` on a worker whose auvtune is the driver's (:func:`code_identity`); a
    worker of other code is refused, as its figures would enter the study as the
    driver's."""
    mine = code_identity()
    if identity != mine:
        raise invalid(
            "dask worker's auvtune",
            mine,
            f"{identity}, the driver's (every worker runs the study's code: install the same "
            "auvtune on each)",
        )
    return fn(*args)


def make_executor(executor=None, scheduler: str | None = None, notice=None):
    """An executor from a name (``local``/``dask``) or an object; returns ``(executor, owned)``.
    ``notice`` is told what a dask executor finds worth a word (a scheduler without
    workers)."""
    if scheduler is not None:
        check("--scheduler", scheduler, OPTIONS["--scheduler"])
    if isinstance(executor, str):
        check("--executor", executor, OPTIONS["--executor"])
    if executor is None or executor == "local":
        if scheduler is not None:
            raise invalid(
                "--scheduler",
                scheduler,
                "None with the local executor (a scheduler needs --executor dask)",
            )
        return LocalExecutor(), True
    if executor == "dask":
        return DaskExecutor(scheduler, notice=notice), True
    if hasattr(executor, "submit") and hasattr(executor, "next_done"):
        return executor, False
    try:  # a distributed.Client
        from distributed import Client

        if isinstance(executor, Client):
            return DaskExecutor(client=executor, notice=notice), True
    except ImportError:  # pragma: no cover
        pass
    raise invalid("executor", executor, "local, dask, a Client or an executor object")

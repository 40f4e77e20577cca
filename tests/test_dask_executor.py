"""The dask.distributed executor gives the local executor's results."""

from __future__ import annotations

import contextlib
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from search_helpers import EXPLAIN_PARAMS, SMALL_ASSUMPTIONS, assert_same_trials, assumption_grid

import auvtune
from auvtune import search
from auvtune.errors import ValidationError
from auvtune.executors import DaskExecutor, _same_version, code_identity, make_executor
from auvtune.scenarios import RobustSpec, ScenarioSet, Uncertainty, load_scenarios
from auvtune.thrusters import default_model
from auvtune.vehicle import default_vehicle

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    # real worker processes: chunks and results cross process boundaries (pickling)
    with (
        LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",  # any free port: a running dask (8787) is not ours
            silence_logs=40,
        ) as cluster,
        Client(cluster) as c,
    ):
        yield c


@pytest.mark.slow
def test_local_cluster_gives_the_local_results(client, tmp_path):
    cfg = search.default_config("heading", accuracy=2, search={"eta": (0.5, 1.5, 1.0)})
    local = search.run_study(cfg, search.MemoryStore(), chunk_size=64)
    exe = DaskExecutor(client=client)
    remote = search.run_study(cfg, tmp_path / "dask.db", executor=exe, chunk_size=37)
    assert remote.stats["executor"] == "dask"
    assert remote.counts()["candidates"] == 190 * 2
    workers = {w for w in client.run(lambda: 1)}
    assert len(workers) == 2
    assert_same_trials(remote, local)
    assert remote.best().params == local.best().params


@pytest.mark.slow
def test_dask_scheduler_address_via_the_cli_path(client, tmp_path):
    cfg = search.default_config("surge", accuracy=10)
    by_address = search.run_study(
        cfg, tmp_path / "a.db", executor="dask", scheduler=client.scheduler.address
    )
    local = search.run_study(cfg, search.MemoryStore())
    assert_same_trials(by_address, local)


def test_bad_scheduler_is_a_clear_error():
    with pytest.raises(ValidationError, match="expected ADDRESS"):
        make_executor("dask", None)
    with pytest.raises(ValidationError, match="cannot connect"):
        DaskExecutor("tcp://127.0.0.1:9", timeout=1)
    with pytest.raises(ValidationError, match="expected local or dask"):
        make_executor("spark")


@contextlib.contextmanager
def _server(reply: bytes | None):
    """A TCP server on a free port that is no dask scheduler: it sends ``reply`` to each
    connection (an HTTP answer, say) or, with None, accepts and never answers."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    held = []

    def serve():
        while True:
            try:
                c, _ = srv.accept()
            except OSError:
                return
            held.append(c)
            if reply is not None:
                with contextlib.suppress(OSError):
                    c.sendall(reply)

    threading.Thread(target=serve, daemon=True).start()
    try:
        yield f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    finally:
        srv.close()
        for c in held:
            c.close()


@pytest.mark.parametrize(
    "address, words",
    [
        ("tcp://127.0.0.1", "cannot connect: ValueError"),  # no port
        # refused or timed out: either in one line
        pytest.param("foo://x", "running dask scheduler (", marks=pytest.mark.slow),
        # its 6 s are the connection's timeout, waited by design
        pytest.param("silent", "nothing answered as one within 6 s", marks=pytest.mark.slow),
        ("http", "cannot connect"),
    ],
)
def test_an_address_that_is_no_dask_scheduler_is_one_line_in_bounded_time(address, words):
    """A malformed address, a server that accepts and never answers (the dashboard's HTTP
    port is one), one that answers HTTP (it made distributed allocate 3 EiB): each a
    ValidationError naming --scheduler, within the timeout and a few seconds.

    Each runs in a child process, as a command would: a connection given up on goes on in
    its thread until the server lets it go, and while it tears down, distributed's next
    client in the same process waits for it (which made the next case time out once)."""
    import json
    import subprocess
    import sys

    code = (
        "import json, sys, time\n"
        "from auvtune.errors import ValidationError\n"
        "from auvtune.executors import DaskExecutor\n"
        "t0 = time.monotonic()\n"
        "try:\n"
        "    DaskExecutor(sys.argv[1], timeout=1)\n"
        "    out = None\n"
        "except ValidationError as exc:\n"
        "    out = str(exc)\n"
        "print(json.dumps([out, time.monotonic() - t0]))\n"
    )
    reply = {"silent": None, "http": b"HTTP/1.1 200 OK\r\n\r\n" + b"x" * 64}
    with contextlib.ExitStack() as stack:
        if address in reply:
            address = stack.enter_context(_server(reply[address]))
        r = subprocess.run(
            [sys.executable, "-c", code, address], capture_output=True, text=True, timeout=120
        )
    assert r.returncode == 0, r.stderr
    message, seconds = json.loads(r.stdout.strip().splitlines()[-1])
    assert message is not None, "accepted"
    assert seconds < 30  # bounded (6 s for the silent one), not for ever
    assert message.startswith(f"--scheduler = {address!r}: expected the address of")
    assert words in message and "\n" not in message


def test_a_scheduler_without_workers_is_said_and_waited_for(tmp_path):
    """Chunks wait on a scheduler until a worker joins (an adaptive cluster starts workers
    for queued work): the run says so, then finishes once one has joined."""
    from distributed import LocalCluster

    cfg = search.default_config("surge", accuracy=10)
    notes = []
    with LocalCluster(n_workers=0, processes=False, dashboard_address=":0") as cluster:
        address = cluster.scheduler_address
        joined = threading.Timer(1.0, lambda: cluster.scale(1))
        joined.start()
        study = search.run_study(
            cfg, tmp_path / "w.db", executor="dask", scheduler=address, notice=notes.append
        )
        joined.join()
    assert notes == [
        f"the dask scheduler at {address} has no worker yet: the chunks wait there until one "
        f"joins (`dask worker {address}` starts one)"
    ]
    assert_same_trials(study, search.run_study(cfg, search.MemoryStore()))
    study.store.close()


def test_a_scheduler_lost_mid_run_is_one_line_and_keeps_the_written_chunks(tmp_path):
    from distributed import LocalCluster

    cfg = search.default_config("heading", accuracy=1)
    db = tmp_path / "d.db"
    cluster = LocalCluster(n_workers=1, processes=False, dashboard_address=":0")
    address = cluster.scheduler_address

    def lose_the_scheduler(p):
        if p.done >= 400:
            cluster.close()

    with pytest.raises(ValidationError) as exc:
        search.run_study(
            cfg,
            db,
            executor="dask",
            scheduler=address,
            chunk_size=200,
            progress=lose_the_scheduler,
        )
    assert str(exc.value).startswith(
        f"--scheduler = {address!r}: expected a dask scheduler that stays up for the run (its "
        "work was cancelled"
    )
    assert str(exc.value).endswith(
        "; the chunks finished before are kept: run the same command to resume)"
    )
    resumed = search.run_study(cfg, db, chunk_size=200)
    assert 0 < resumed.stats["resumed_from"] < resumed.counts()["candidates"]
    assert resumed.counts()["complete"]
    assert_same_trials(resumed, search.run_study(cfg, search.MemoryStore(), chunk_size=200))
    resumed.store.close()


@pytest.mark.slow
def test_a_client_that_fails_to_close_after_its_scheduler_is_lost_keeps_the_one_line(
    tmp_path, monkeypatch
):
    """The run closes its client in a finally clause: closing a client whose scheduler is
    gone may raise distributed's CommClosedError (an OSError), which replaced the run's
    one-line refusal with a traceback."""
    import distributed
    from distributed import LocalCluster
    from distributed.comm.core import CommClosedError

    original = distributed.Client.close

    def close_then_fail(self, *args, **kwargs):
        original(self, *args, **kwargs)
        raise CommClosedError("in: the scheduler went away")

    monkeypatch.setattr(distributed.Client, "close", close_then_fail)
    cluster = LocalCluster(n_workers=1, processes=False, dashboard_address=":0")
    address = cluster.scheduler_address

    def lose_the_scheduler(p):
        if p.done >= 400:
            cluster.close()

    cfg = search.default_config("heading", accuracy=1)
    with pytest.raises(ValidationError, match="expected a dask scheduler that stays up"):
        search.run_study(
            cfg,
            tmp_path / "d.db",
            executor="dask",
            scheduler=address,
            chunk_size=200,
            progress=lose_the_scheduler,
        )


def test_a_worker_of_another_auvtune_version_is_refused(client):
    """The task a worker runs checks the driver's code identity against its own first:
    figures of other code never enter a study."""
    mine = code_identity()
    assert mine.startswith(auvtune.__version__ + "+")
    ok = client.submit(_same_version, mine, sum, [1, 2], pure=False)
    assert ok.result() == 3
    bad = client.submit(_same_version, "0.0.0+other", sum, [1, 2], pure=False)
    with pytest.raises(ValidationError) as exc:
        bad.result()
    assert str(exc.value) == (
        f"dask worker's auvtune = {mine!r}: expected 0.0.0+other, the driver's "
        "(every worker runs the study's code: install the same auvtune on each)"
    )


def test_the_code_identity_follows_every_file_not_the_version_string(tmp_path):
    import shutil

    package = Path(auvtune.__file__).parent
    copy = tmp_path / "auvtune"
    shutil.copytree(package, copy, ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    assert code_identity(copy) == code_identity(package)
    engine = copy / "engine.py"
    engine.write_bytes(engine.read_bytes() + b"\n")  # one byte more, the same version
    edited = code_identity(copy)
    table = next((copy / "data").glob("*.toml"))
    table.write_text(table.read_text() + "\n")
    assert len({code_identity(package), edited, code_identity(copy)}) == 3


@pytest.mark.slow
def test_robust_study_on_the_cluster_gives_the_local_results(client, tmp_path):
    """A robust study ships its scenario set and thruster model to the workers: the
    cluster's trials equal the local ones, candidate by candidate."""
    s = load_scenarios()
    small = ScenarioSet(
        "small", "", Uncertainty(samples=2, percent=20.0, seed=3), s.disturbances, s.noise
    )
    cfg = search.default_config(
        "heading",
        accuracy=8,
        vehicle=default_vehicle().with_thrusters(default_model()),
        robust=RobustSpec(small, statistic="worst"),
    )
    local = search.run_study(cfg, search.MemoryStore(), chunk_size=16)
    remote = search.run_study(
        cfg, tmp_path / "robust.db", executor=DaskExecutor(client=client), chunk_size=7
    )
    assert (
        remote.stats["executor"] == "dask"
        and remote.counts()["candidates"] == local.counts()["candidates"]
    )
    assert_same_trials(remote, local)
    assert remote.best().params == local.best().params


@pytest.mark.slow
def test_the_new_controllers_on_dask_give_the_local_results(client, tmp_path):
    """A lag-aware diving study (five parameters, the store's p5) and a surge study that
    searches back-calculation's tracking time on T200 thrusters (saturating candidates,
    which amplify any difference of the last bits: the workers load the kernels from the
    cache that the test process may have compiled), on worker processes: the local trials."""
    vt = default_vehicle().with_thrusters(default_model())
    for cfg in (
        search.default_config("diving", accuracy=2, refine=None, vehicle=vt, lag_aware=True),
        search.default_config(
            "surge",
            accuracy=10,
            vehicle=vt,
            antiwindup="back-calculation-delivered",
            search={"tracking_time": (0.01, 0.11, 0.05)},
        ),
    ):
        local = search.run_study(cfg, search.MemoryStore(), chunk_size=16)
        remote = search.run_study(
            cfg,
            tmp_path / f"{cfg.subsystem}.db",
            executor=DaskExecutor(client=client),
            chunk_size=7,
        )
        assert_same_trials(remote, local)
        assert len(remote.best().params) == len(cfg.names)
        extras = {t.extras.get("tracking_time") for t in remote.trials()}
        assert extras == ({None} if cfg.subsystem == "diving" else {0.01, 0.06, 0.11})


@pytest.mark.slow
def test_an_assumption_search_on_the_cluster_gives_the_local_answer(client, tmp_path):
    """The search of the paper's open assumptions, its chunks on two worker processes, and a
    refinement level decided from what they wrote."""
    from auvtune.report.explain import explain

    grid = assumption_grid({**SMALL_ASSUMPTIONS, "epsilon": [0.0, 0.01]}, levels=1)
    params = EXPLAIN_PARAMS
    v = default_vehicle()
    local = explain(v, params, grid=grid)
    exe = DaskExecutor(client=client)
    remote = explain(v, params, grid=grid, db=tmp_path / "explain.db", executor=exe, chunk_size=5)
    assert remote["evaluated"] == local["evaluated"] == 32 + local["refined"]
    for key in ("top", "default", "closes", "levels", "unexplained"):
        assert remote[key] == local[key], key


@pytest.mark.slow
def test_the_command_line_says_a_lost_scheduler_in_one_line_without_distributeds_log(tmp_path):
    """`auvtune tune --executor dask` whose scheduler goes away mid-run: the one line of the
    executor and exit code 2, not distributed's reconnection log and tracebacks before it;
    the chunks written before are in the database."""
    from distributed import LocalCluster

    db = tmp_path / "lost.db"
    cluster = LocalCluster(
        n_workers=1,
        threads_per_worker=1,
        processes=False,
        protocol="tcp",  # reachable from the command's own process
        dashboard_address=":0",
        silence_logs=50,
    )
    address = cluster.scheduler_address
    cmd = [sys.executable, "-m", "auvtune.cli", "tune", "heading", "--accuracy", "0.25"]
    cmd += ["--executor", "dask", "--scheduler", address, "--chunk-size", "100", "--db", str(db)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rows, deadline = 0, time.monotonic() + 120
    try:
        while rows < 300 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
            with contextlib.suppress(sqlite3.Error), sqlite3.connect(db, timeout=1) as c:
                rows = c.execute("SELECT count(*) FROM trials").fetchone()[0]
    finally:
        cluster.close()
    _, err = proc.communicate(timeout=120)
    assert rows >= 300, err
    lines = err.strip().splitlines()
    assert proc.returncode == 2, err  # its stderr says why, when it is not
    assert lines[-1].startswith(
        f"error: --scheduler = {address!r}: expected a dask scheduler that stays up for the run"
    )
    assert "Traceback" not in err and "distributed." not in err, err
    assert all(ln.startswith(("pre-flight:", "[", "error:")) for ln in lines if ln), err
    with sqlite3.connect(db) as c:
        kept = c.execute("SELECT count(*) FROM trials").fetchone()[0]
    assert 300 <= kept < 12_720

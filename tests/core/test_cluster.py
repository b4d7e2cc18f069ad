"""The Cluster Address (the add-on preference) and --scheduler (the file command, the batch), as a hostile
user gives them: an address that is not a scheduler's is refused in one line before any work; connections
that fail leave no Client open and no thread behind, and never hang; a dense job never connects.

Only loopback addresses: a port nothing listens on (bound, read and closed), or one this test listens on
and never answers (so any attempt to reach a scheduler there is seen, and none can succeed).
"""
from __future__ import annotations

import dataclasses
import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import core
from core.job import process
from core.errors import WeatheringError

ROOT = Path(__file__).resolve().parents[2]
SMALL = core.WeatherSettings(resolution=24, radius=1.5, iterations=2, smoothing=0.5)
TILED = dataclasses.replace(SMALL, tile_size=16)

MALFORMED = [
    ("tcp://127.0.0.1:notaport", "the port 'notaport' is not a whole number from 1 to 65535"),
    ("not a url", "it has spaces in it"),
    ("tcp://127.0.0.1", "it has no port"),
    ("tcp://127.0.0.1:", "it has no port"),
    ("tcp://127.0.0.1:0", "the port '0' is not a whole number from 1 to 65535"),
    ("tcp://127.0.0.1:65536", "the port '65536' is not a whole number from 1 to 65535"),
    ("tcp://:8786", "it has no host"),
    ("http://127.0.0.1:8787", "http:// is a web page's (the dashboard's"),
    ("udp://127.0.0.1:8786", "the scheme 'udp' is not one Dask connects to here"),
    ("tcp://::1:8786", "an IPv6 address goes in brackets"),
    ("tcp://[::1:8786", "the [ of an IPv6 address has no ]"),
    ("tcp://[::g]:8786", "[::g] is not an IPv6 address"),
    ("tcp://127.0.0.1:8786/status", "only host:port may follow the scheme"),
    ("tcp://sched!:8786", "'sched!' is not a host name or an IP address"),
]


def box_item(name="a"):
    v = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    t = np.array([tri for a, b, c, d in quads for tri in ((a, b, c), (a, c, d))])
    return SimpleNamespace(name=name, vertices=v, triangles=t)


def free_port() -> int:
    """A loopback port nothing listens on (the system's choice, so no other test holds it)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Silent:
    """A loopback port that takes connections and never answers: no scheduler is there, and every
    attempt to reach one is counted (the kernel completes each connection into the backlog)."""

    def __init__(self):
        self.socket = socket.socket()
        self.socket.bind(("127.0.0.1", 0))
        self.socket.listen(64)
        self.address = f"tcp://127.0.0.1:{self.socket.getsockname()[1]}"

    def attempts(self) -> int:
        self.socket.setblocking(False)
        count = 0
        while True:
            try:
                connection, _ = self.socket.accept()
            except BlockingIOError:
                return count
            connection.close()
            count += 1

    def __enter__(self):
        return self

    def __exit__(self, *_):
        self.socket.close()


def one_line(exc) -> str:
    message = str(exc)
    assert "\n" not in message and "Traceback" not in message, message
    return message


def run_job(job, where):
    if where == "child":
        job.start()
        assert job.wait(timeout=300)
    else:
        job._run_here()
    return job


# --- item 7: an address that is not a scheduler's -----------------------------------------------------------

@pytest.mark.parametrize("address, why", MALFORMED)
def test_an_address_that_is_not_a_schedulers_is_refused_in_one_line_before_any_work(address, why):
    want = (f"the cluster address {address!r} is not a Dask scheduler address: {why}")
    # the job: refused as it is made (the operator's prepare_job), before anything runs
    with pytest.raises(WeatheringError) as made:
        process.WeatherJob([box_item()], SMALL, cluster=address)
    assert one_line(made.value).startswith(want), made.value
    assert one_line(made.value).endswith("give scheme://host:port (tcp://127.0.0.1:8786 is a scheduler on this "
                                         "machine), or clear it to run here")
    # the file command's and the batch's executor
    with pytest.raises(WeatheringError) as direct:
        process.cluster_executor(address)
    assert one_line(direct.value).startswith(want)


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:8786", "127.0.0.1:8786", "  tcp://localhost:8786 ",
                                     "tcp://[::1]:8786", "tls://scheduler:8786", "ws://10.0.0.5:8786",
                                     "tcp://dask_scheduler:8786", ""])
def test_what_dask_connects_to_is_not_refused(address):
    assert process.check_cluster_address(address) == address.strip()
    process.WeatherJob([box_item()], SMALL, cluster=address)


def file_command(*args, timeout=120):
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    code = ("import runpy, sys; sys.modules['bpy'] = None; sys.argv = sys.argv[1:]; "
            "runpy.run_path(sys.argv[0], run_name='__main__')")
    proc = subprocess.run([sys.executable, "-c", code, str(ROOT / "scripts" / "weather_file.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=str(ROOT), env=env)
    return proc.returncode, proc.stdout, proc.stderr


def batch(*args, timeout=300):
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "weather_batch.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=str(ROOT), env=env)
    return proc.returncode, proc.stdout, proc.stderr


def only_error(prog, stdout, stderr) -> str:
    assert "Traceback" not in stdout + stderr, stdout[-2000:] + stderr[-2000:]
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{prog}: error: "), stderr
    return lines[0].removeprefix(f"{prog}: error: ")


@pytest.mark.parametrize("address, why", [MALFORMED[0], MALFORMED[1]])
def test_the_file_command_refuses_a_bad_scheduler_with_exit_2_before_reading(tmp_path, address, why):
    # Not a mesh: read, it would be exit 3. The address is refused first.
    garbage = tmp_path / "garbage.obj"
    garbage.write_text("this is not a mesh\n")
    out = tmp_path / "out.ply"
    code, stdout, stderr = file_command(garbage, out, "--scheduler", address)
    assert code == 2 and not out.exists(), stdout + stderr
    assert only_error("weather_file.py", stdout, stderr).startswith(
        f"--scheduler: the cluster address {address!r} is not a Dask scheduler address: {why}")


def test_the_file_command_refuses_a_scheduler_nobody_runs_with_exit_2(tmp_path):
    garbage = tmp_path / "garbage.obj"
    garbage.write_text("this is not a mesh\n")
    port = free_port()
    code, stdout, stderr = file_command(garbage, tmp_path / "out.ply", "--scheduler", f"tcp://127.0.0.1:{port}")
    assert code == 2
    assert only_error("weather_file.py", stdout, stderr) == (
        f"--scheduler: cannot connect to the cluster at tcp://127.0.0.1:{port}: nothing listens on port {port} "
        "there (connection refused); check the address and that its scheduler runs, or clear it to run here")


@pytest.fixture
def one_asset(tmp_path):
    trimesh = pytest.importorskip("trimesh")  # the batch's reader and writer
    trimesh.creation.box((1.0, 0.6, 0.4)).export(tmp_path / "box.stl")
    manifest = tmp_path / "manifest.csv"
    manifest.write_text("input,output,resolution,radius\nbox.stl,box_out.ply,16,1\n")
    return manifest


@pytest.mark.parametrize("address, why", [MALFORMED[0], MALFORMED[1]])
def test_the_batch_refuses_a_bad_scheduler_with_exit_2_before_any_work(one_asset, address, why):
    out = one_asset.parent / "box_out.ply"
    code, stdout, stderr = batch(one_asset, "--scheduler", address, "--quiet")
    assert code == 2 and not out.exists(), stdout + stderr
    assert only_error("weather_batch.py", stdout, stderr).startswith(
        f"--scheduler: the cluster address {address!r} is not a Dask scheduler address: {why}")
    # also when every asset is finished, so the batch would connect to nothing
    assert batch(one_asset, "--workers", "1", "--quiet")[0] == 0 and out.is_file()
    code, stdout, stderr = batch(one_asset, "--scheduler", address, "--quiet")
    assert code == 2 and only_error("weather_batch.py", stdout, stderr).startswith("--scheduler: ")


# --- item 8: failed connections close what they opened, within a bound, and never hang ----------------------

ROUNDS = textwrap.dedent("""
    import dataclasses, gc, json, socket, sys, threading
    sys.path.insert(0, sys.argv[1])
    import numpy as np
    from types import SimpleNamespace
    import core
    from core.job import process
    from core.errors import WeatheringError

    def port():
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]

    v = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    t = np.array([tri for a, b, c, d in quads for tri in ((a, b, c), (a, c, d))])
    box = SimpleNamespace(name="a", vertices=v, triangles=t)
    tiled = core.WeatherSettings(resolution=24, radius=1.5, iterations=2, smoothing=0.5, tile_size=16)
    silent = socket.socket()
    silent.bind(("127.0.0.1", 0))
    silent.listen(64)
    quiet = f"tcp://127.0.0.1:{silent.getsockname()[1]}"

    def left_open():
        # Threads beyond Dask's one shared offload pool, and Clients the collector would still close.
        import distributed
        threads = sorted(t.name for t in threading.enumerate()
                         if t is not threading.main_thread() and not t.name.startswith("Dask-Offload"))
        clients = [c.status for c in gc.get_objects() if isinstance(c, distributed.Client) and c.status != "closed"]
        return threads, clients

    seen = []
    for round_ in range(int(sys.argv[2])):
        unreachable = f"tcp://127.0.0.1:{port()}"
        attempts = [("job", a) for a in ("tcp://127.0.0.1:notaport", "not a url", unreachable)]
        attempts += [("executor", a) for a in ("tcp://127.0.0.1:notaport", "not a url", unreachable)]
        attempts += [("silent", quiet)]
        for how, address in attempts:
            try:
                if how == "job":
                    process.WeatherJob([box], tiled, cluster=address).run()
                elif how == "executor":
                    process.cluster_executor(address)
                else:  # accepts and never answers: Dask's own timeout does not cover that
                    process.ClusterExecutor(address, timeout=2).connect()
                outcome = "connected"
            except WeatheringError as exc:
                outcome = str(exc)
            threads, clients = left_open()
            seen.append({"how": how, "address": address, "outcome": outcome, "threads": threads,
                         "clients": clients})
            if threads or clients or outcome == "connected":
                break
        else:
            continue
        break
    print(json.dumps(seen))
""")


def test_malformed_then_unreachable_addresses_round_after_round_all_refuse_promptly_and_leave_nothing_open():
    """The issue's hang: a failed Client closed by the collector while the next one started. Each attempt
    must end in a one-line refusal with no Client left for the collector and no thread left running;
    the child's generous overall timeout turns a hang into a failure."""
    rounds = 4
    try:
        proc = subprocess.run([sys.executable, "-c", ROUNDS, str(ROOT), str(rounds)], capture_output=True,
                              text=True, timeout=600, cwd=str(ROOT))
    except subprocess.TimeoutExpired as hung:
        pytest.fail(f"the attempts hung: {hung.stdout!r} {hung.stderr[-3000:] if hung.stderr else ''}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    seen = json.loads(proc.stdout.strip().splitlines()[-1])
    assert len(seen) == 7 * rounds, seen[-1]
    for attempt in seen:
        assert attempt["threads"] == [] and attempt["clients"] == [], attempt
        outcome = attempt["outcome"]
        assert "\n" not in outcome
        if attempt["address"] in ("tcp://127.0.0.1:notaport", "not a url"):
            assert outcome.startswith(f"the cluster address {attempt['address']!r} is not a Dask scheduler address")
        elif attempt["how"] == "silent":
            assert outcome == (f"cannot connect to the cluster at {attempt['address']}: no answer from a scheduler "
                               "within 2 s; check the address and that its scheduler runs, or clear it to run here")
        else:
            port = attempt["address"].rpartition(":")[2]
            assert f"cannot connect to the cluster at {attempt['address']}: nothing listens on port {port} there" \
                   " (connection refused)" in outcome, outcome
            assert outcome.startswith("'a': ") == (attempt["how"] == "job"), outcome


# --- item 9: a dense job runs here without connecting; a tiled one connects --------------------------------

@pytest.mark.parametrize("where", ["here", "child"])
def test_a_dense_job_with_an_unreachable_cluster_runs_here_and_never_tries_to_connect(where):
    src = box_item()
    want = core.weather_mesh(src.vertices, src.triangles, SMALL)
    with Silent() as silent:
        for address in (silent.address, f"tcp://127.0.0.1:{free_port()}"):
            job = run_job(process.WeatherJob([src], SMALL, cluster=address), where)
            assert job.error is None and not job.cancelled, job.error
            np.testing.assert_array_equal(job.results[0].vertices, want.vertices)
            np.testing.assert_array_equal(job.results[0].faces, want.faces)
        assert silent.attempts() == 0  # not even the TCP connection a scheduler's handshake starts with


@pytest.mark.parametrize("where", ["here", "child"])
def test_a_tiled_job_with_the_same_unreachable_cluster_is_refused_in_one_line(where):
    port = free_port()
    job = run_job(process.WeatherJob([box_item()], TILED, cluster=f"tcp://127.0.0.1:{port}"), where)
    assert isinstance(job.error, WeatheringError) and job.results == [None]
    assert one_line(job.error) == (
        f"'a': cannot connect to the cluster at tcp://127.0.0.1:{port}: nothing listens on port {port} there "
        "(connection refused); check the address and that its scheduler runs, or clear it to run here")


def test_a_tiled_job_reaches_for_the_cluster_and_gives_up_within_the_bound(monkeypatch):
    # What the dense job's silence is measured against: a tiled job's attempt is seen, and a port that
    # never answers is refused after the connection's bound rather than waited on.
    monkeypatch.setattr(process, "CONNECT_TIMEOUT", 2.0)
    with Silent() as silent:
        job = run_job(process.WeatherJob([box_item()], TILED, cluster=silent.address), "here")
        assert silent.attempts() >= 1
    assert one_line(job.error) == (
        f"'a': cannot connect to the cluster at {silent.address}: no answer from a scheduler within 2 s; check "
        "the address and that its scheduler runs, or clear it to run here")

"""A weathering job that the caller can watch and stop at once: ``weather_mesh`` for each input.

``run()`` works in this process (headless scripts, the operator's execute). ``start()`` runs the same work
in a child Python process that the main thread polls (``done``, ``fraction``, ``message``) and may
``cancel()``. A process, not a thread, because the heavy steps are C code that holds the GIL for seconds
at a time (edt's distance transform, scikit-image's marching cubes): on a thread they freeze Blender's
interface and cannot be interrupted, while a child process is killed the moment the artist presses Esc,
and its memory is given back with it.

The child imports this same ``core`` package from its folder under this package's own module name, and
only plain data crosses the pipe (dicts, tuples, arrays), so no Blender module is needed there.
"""
from __future__ import annotations

import asyncio
import dataclasses
import ipaddress
import os
import pickle
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
from collections import deque
from concurrent.futures import Executor
from pathlib import Path
from typing import Optional, Sequence

from ..errors import Cancelled, WeatheringError
from ..surface.carry import Carried, CarryRequest, carry_result
from ..settings import ProgressFn, WeatherSettings, settings_from_dict
from .result import WeatheredMesh
from .run import weather_mesh

# The child loads the whole engine package (core), of which this module is core.job.process.
CORE_DIR = Path(__file__).resolve().parent.parent
CORE_PACKAGE = __name__.rsplit(".", 2)[0]

# The child's side of the pipe: set up sys.path and `core` as the parent has them, then weather.
_CHILD = r"""
import importlib.util, os, pickle, sys
out = os.fdopen(os.dup(1), "wb", buffering=0)
os.dup2(2, 1)  # a stray print must not corrupt the result stream
header = pickle.load(sys.stdin.buffer)
sys.path[:] = header["sys_path"]
name, folder = header["package"], header["folder"]
for i in range(1, name.count(".") + 1):  # parents of the package only have to exist for its imports
    parent = ".".join(name.split(".")[:i])
    sys.modules.setdefault(parent, type(sys)(parent))
spec = importlib.util.spec_from_file_location(name, os.path.join(folder, "__init__.py"),
                                              submodule_search_locations=[folder])
package = importlib.util.module_from_spec(spec)
sys.modules[name] = package
spec.loader.exec_module(package)
importlib.import_module(name + ".job.process").child_main(sys.stdin.buffer, out)
"""


def python_executable() -> Optional[str]:
    """The Python interpreter that runs child jobs: Blender's own (``sys.executable`` in Blender is its
    bundled Python, in the bpy module the venv's), or None when this process has none to offer."""
    exe = sys.executable
    if exe and os.path.isfile(exe) and Path(exe).name.lower().startswith("python"):
        return exe
    return None


class WeatherJob:
    """Weathers every input (anything with ``name``, ``vertices``, ``triangles``; optionally
    ``voxel_size``, world units, to use instead of the settings' for that input, and ``hint``, a sentence
    added to a refusal about it) in turn.

    An input may also have ``carry``, a ``core.surface.carry.CarryRequest``: its source's UV maps, point
    attributes and materials are then mapped onto the result where it is weathered, into ``carried`` (one
    ``Carried`` or None per input), so the caller (a live preview on Blender's main thread) only writes them.

    After it ends, ``results`` holds one ``WeatheredMesh`` per input, or ``error`` the exception that
    stopped it (a ``WeatheringError`` or ``MemoryError`` for the user; anything else is a bug), or
    ``cancelled`` is true.

    memory_budget: bytes a job may use (None: the memory available), which also decides when a job runs
    in tiles; cluster: a Dask scheduler address (``tcp://host:8786``) whose workers run the tiles of a
    tiled job, from the process that weathers (see :func:`cluster_executor`): connected to only when a job
    runs in tiles, so a dense one runs here whether or not the cluster is there; one that is not a
    scheduler address is a WeatheringError here, before any work.
    """

    def __init__(self, inputs: Sequence, settings: WeatherSettings,
                 on_progress: Optional[ProgressFn] = None, *, memory_budget: Optional[int] = None,
                 cluster: str = ""):
        self.inputs = list(inputs)
        self.settings = settings
        self.memory_budget = memory_budget
        self.cluster = check_cluster_address(cluster)  # a typo is refused before any work
        self.results: list[Optional[WeatheredMesh]] = [None] * len(self.inputs)
        self.carried: list[Optional[Carried]] = [None] * len(self.inputs)
        self.error: Optional[BaseException] = None
        self.cancelled = False
        self.on_progress = on_progress
        self._cancel = threading.Event()
        self._lock = threading.Lock()
        self._fraction = 0.0
        self._message = "starting"
        self._thread: Optional[threading.Thread] = None
        self._process: Optional[subprocess.Popen] = None

    @property
    def fraction(self) -> float:
        with self._lock:
            return self._fraction

    @property
    def message(self) -> str:
        with self._lock:
            return self._message

    @property
    def done(self) -> bool:
        return self.cancelled or self._thread is None or not self._thread.is_alive()

    def run(self) -> None:
        """Weather every input in this process; raises WeatheringError, MemoryError or Cancelled."""
        executor, close = cluster_executor(self.cluster, lazy=True)  # connected only if a job runs in tiles
        try:
            for index, item in enumerate(self.inputs):
                if self._cancel.is_set():
                    raise Cancelled("cancelled")
                self.results[index] = weather_input(
                    item.name, item.vertices, item.triangles, self._settings_for(item), self._progress_for(index),
                    getattr(item, "hint", ""), getattr(item, "point_mask", None), executor=executor,
                    memory_budget=self.memory_budget)
                self.carried[index] = carry_input(getattr(item, "carry", None), self.results[index])
                self._set_progress((index + 1) / len(self.inputs), f"{item.name}: done")
        finally:
            close()

    def start(self) -> None:
        """Run the job in a child process (in a thread of this one where no interpreter is at hand)."""
        _ignore_broken_pipes()
        target = self._run_child if python_executable() else self._run_here
        self._thread = threading.Thread(target=target, name="stone-weathering", daemon=True)
        self._thread.start()

    def cancel(self) -> None:
        """Stop now: a child process is killed at once; work in this process stops at its next report."""
        with self._lock:
            self._cancel.set()
            process = self._process
            if process is not None and process.poll() is None:
                process.kill()
                self.cancelled = True

    def wait(self, timeout: Optional[float] = None) -> bool:
        if self._thread is not None:
            self._thread.join(timeout)
        return self._thread is None or not self._thread.is_alive()

    # -- in this process ------------------------------------------------------------------------------

    def _run_here(self) -> None:
        try:
            self.run()
        except Cancelled:
            self.cancelled = True
        except Exception as e:  # noqa: BLE001 — carried to the main thread, which reports or re-raises it
            self.error = e

    def _settings_for(self, item) -> WeatherSettings:
        size = getattr(item, "voxel_size", None)
        return self.settings if size is None else dataclasses.replace(self.settings, voxel_size=size)

    def _progress_for(self, index: int) -> ProgressFn:
        count = len(self.inputs)
        name = self.inputs[index].name

        def progress(fraction: float, message: str) -> None:
            if self._cancel.is_set():
                raise Cancelled("cancelled")
            fraction = min(max(float(fraction), 0.0), 1.0)
            self._set_progress((index + fraction) / count, f"{name}: {message}")

        return progress

    def _set_progress(self, fraction: float, message: str) -> None:
        with self._lock:
            self._fraction = fraction
            self._message = message
        if self.on_progress is not None:
            self.on_progress(fraction, message)

    # -- in a child process ---------------------------------------------------------------------------

    def _run_child(self) -> None:
        if self._cancel.is_set():
            self.cancelled = True
            return
        try:
            child = _take_spare() or _Child()
        except OSError:
            self._process = None
            return self._run_here()
        process = self._process = child.process
        if self._cancel.is_set():  # Esc between the start and the launch
            process.kill()
        child.stderr.clear()
        answered = False
        try:
            _send_request(process.stdin, self.inputs, self.settings, self.memory_budget, self.cluster)
            self._read_replies(process.stdout)
            answered = True
        except (BrokenPipeError, EOFError, OSError, pickle.UnpicklingError):
            pass  # the child died; its exit status says how
        finally:
            # A child that has answered goes back among the spares while spares are wanted (a live
            # preview's next job then starts at once, not after a fresh interpreter's imports); otherwise
            # it is killed rather than waited for: its interpreter's teardown (numpy, scipy) takes a good
            # part of a second. One with a cluster closes its client itself and ends.
            # (Only after a success: a child that ran out of memory or hit a bug starts afresh.)
            kept = (answered and self.error is None and not self.cluster and not self._cancel.is_set()
                    and _keep(child, self))
            code = 0
            if not kept:
                if process.poll() is None and (self._cancel.is_set() or (answered and not self.cluster)):
                    process.kill()
                try:  # a request cut off by a kill leaves unsent bytes that must not be flushed later
                    process.stdin.close()
                except OSError:
                    pass
                code = process.wait()
                child.drain.join(timeout=5)
            stderr = list(child.stderr)
        # The next spare starts now, not beside this job: its imports would take a core from it.
        if not kept:
            _refill()
        if self._cancel.is_set():
            self.cancelled = True
        elif self.error is None and any(r is None for r in self.results):
            # Killed from outside: on Linux the out-of-memory killer sends SIGKILL.
            if code in (-9, 137):
                self.error = MemoryError("the weathering process was killed, most likely for lack of memory")
            else:
                self.error = RuntimeError(f"the weathering process stopped with exit code {code}:\n"
                                          + "\n".join(stderr))

    def _read_replies(self, stream) -> None:
        while True:
            kind, *body = _receive(stream)
            if kind == "progress":
                self._set_progress(*body)
            elif kind == "result":
                index, fields = body
                self.results[index] = WeatheredMesh(**fields)
            elif kind == "carried":
                index, fields = body
                self.carried[index] = Carried(**fields)
            elif kind == "error":
                error_type, message = body
                self.error = {"WeatheringError": WeatheringError, "MemoryError": MemoryError}.get(
                    error_type, RuntimeError)(message)
                return
            elif kind == "done":
                return


# Events that still reach Blender while a job runs, so the artist can look around but not edit the scene
# the job was started from.
NAVIGATION_EVENTS = {
    'MIDDLEMOUSE', 'WHEELUPMOUSE', 'WHEELDOWNMOUSE', 'WHEELINMOUSE', 'WHEELOUTMOUSE',
    'TRACKPADPAN', 'TRACKPADZOOM', 'MOUSEROTATE', 'MOUSEMOVE', 'INBETWEEN_MOUSEMOVE',
    'NDOF_MOTION', 'WINDOW_DEACTIVATE',
}


def modal_action(job: "WeatherJob", event_type: str, event_value: str, cancelling: bool) -> str:
    """What the modal loop does with one event: 'CANCEL' the job, 'PASS' it to Blender (navigation),
    'IGNORE' it (editing the scene mid-job), show 'PROGRESS', or 'FINISH' once the worker has stopped."""
    if event_type in {'ESC', 'RIGHTMOUSE'} and event_value == 'PRESS' and not cancelling:
        return 'CANCEL'
    if event_type != 'TIMER':
        return 'PASS' if event_type in NAVIGATION_EVENTS else 'IGNORE'
    return 'FINISH' if job.done else 'PROGRESS'


def weather_input(name: str, vertices, triangles, settings: WeatherSettings,
                  progress: Optional[ProgressFn] = None, hint: str = "", point_mask=None, *, executor=None,
                  memory_budget: Optional[int] = None) -> WeatheredMesh:
    """``weather_mesh`` for one input of a job; a refusal's message says which input it is about
    (the engine sees only arrays), and ends with the input's `hint` if it has one."""
    try:
        return weather_mesh(vertices, triangles, settings, progress=progress, point_mask=point_mask,
                            executor=executor, memory_budget=memory_budget)
    except WeatheringError as e:
        raise WeatheringError(f"'{name}': {e}" + (f"; {hint}" if hint else "")) from None


def carry_input(request: Optional[CarryRequest], result: Optional[WeatheredMesh]) -> Optional[Carried]:
    """The source's surface data mapped onto a weathered input (None without a request or a face)."""
    if request is None or result is None or len(result.faces) == 0:
        return None
    return carry_result(request, result.vertices, result.faces)


def _send(stream, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(struct.pack("<Q", len(data)))
    stream.write(data)
    stream.flush()


def _receive(stream):
    size = stream.read(8)
    if len(size) < 8:
        raise EOFError("the weathering process closed its output")
    (length,) = struct.unpack("<Q", size)
    data = stream.read(length)
    if len(data) < length:
        raise EOFError("the weathering process closed its output")
    return pickle.loads(data)


# Seconds one connection to a cluster may take, the probe's and the Client's each: a scheduler that does not
# answer is refused after this, never waited for.
CONNECT_TIMEOUT = 20.0
# The schemes of Dask's connections over TCP (the probe's); inproc:// is one process's own, and a job runs
# in a child process.
CLUSTER_SCHEMES = ("tcp", "tls", "ws", "wss")
_HOST_NAME = re.compile(r"[A-Za-z0-9_]([A-Za-z0-9_-]{0,61}[A-Za-z0-9_])?(\.[A-Za-z0-9_]([A-Za-z0-9_-]{0,61}[A-Za-z0-9_])?)*\.?")


def check_cluster_address(address) -> str:
    """The address stripped ("" for none), or a WeatheringError unless it is a Dask scheduler's,
    ``[scheme://]host:port``: checked before any work, so a typo is one line, not Dask's traceback."""
    text = (address or "").strip()
    if text:
        _endpoint(text)
    return text


def _endpoint(text: str) -> tuple[str, int]:
    """(host, port) of a cluster address; a WeatheringError that says what is wrong with it."""

    def refuse(why):
        raise WeatheringError(f"the cluster address {text!r} is not a Dask scheduler address: {why}; give "
                              "scheme://host:port (tcp://127.0.0.1:8786 is a scheduler on this machine), or "
                              "clear it to run here")

    if any(c.isspace() for c in text):
        refuse("it has spaces in it")
    scheme, sep, rest = text.partition("://")
    if not sep:
        scheme, rest = "tcp", text  # Dask's default scheme
    if scheme.lower() in ("http", "https"):
        refuse(f"{scheme}:// is a web page's (the dashboard's, port 8787 by default); the scheduler's is "
               "tcp://, port 8786 by default")
    if scheme not in CLUSTER_SCHEMES:
        refuse(f"the scheme {scheme!r} is not one Dask connects to here ({', '.join(CLUSTER_SCHEMES)})")
    if any(c in rest for c in "/?#@"):
        refuse("only host:port may follow the scheme")
    if rest.startswith("["):
        host, bracket, tail = rest[1:].partition("]")
        if not bracket:
            refuse("the [ of an IPv6 address has no ]")
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            refuse(f"[{host}] is not an IPv6 address")
        if tail and not tail.startswith(":"):
            refuse("only :port may follow the ] of an IPv6 address")
        port = tail[1:]
    else:
        host, colon, port = rest.rpartition(":")
        if not colon:
            host, port = rest, None
        if ":" in host:
            refuse("an IPv6 address goes in brackets: tcp://[::1]:8786")
        if not host:
            refuse("it has no host")
        if not _HOST_NAME.fullmatch(host):
            refuse(f"{host!r} is not a host name or an IP address")
    if not port:
        refuse("it has no port (a scheduler listens on 8786 unless told otherwise)")
    if not (port.isascii() and port.isdigit() and 1 <= int(port) <= 65535):
        refuse(f"the port {port!r} is not a whole number from 1 to 65535")
    return host, int(port)


def _cannot_connect(address: str, why: str) -> WeatheringError:
    return WeatheringError(f"cannot connect to the cluster at {address}: {why}; check the address and that its "
                           "scheduler runs, or clear it to run here")


class ClusterExecutor(Executor):
    """The tiles' executor on a Dask cluster, ``Client(address).get_executor()``, which connects at the
    first task it is given (or at ``connect()``): a job that runs dense here never connects.

    The Client runs on an event loop of this executor's own, on a thread it stops with it. It is
    connected there under a timeout that covers the whole of it (Dask's own bounds the TCP connection
    only, and waits for ever for a port that accepts and never answers), and closed by ``shutdown()``,
    or at once when its connection fails: never by the garbage collector, whose ``__del__`` closing a
    failed Client while the next one started has hung a job.
    """

    def __init__(self, address: str, timeout: Optional[float] = None):
        self.address = check_cluster_address(address)
        self.timeout = float(CONNECT_TIMEOUT if timeout is None else timeout)
        self._lock = threading.Lock()
        self._client = None
        self._executor = None
        self._loop: Optional[_LoopThread] = None
        self._shut = False

    def connect(self):
        """The cluster's executor, connecting on the first call; a WeatheringError when it cannot."""
        with self._lock:
            if self._shut:
                raise RuntimeError("cannot schedule new futures after shutdown")
            if self._executor is None:
                self._open()
            return self._executor

    def submit(self, fn, /, *args, **kwargs):
        return self.connect().submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Close the Client (its tasks with it) and stop its loop; each bounded by the timeout."""
        with self._lock:
            self._shut = True
            client, loop = self._client, self._loop
            self._client = self._executor = self._loop = None
        if client is not None:
            try:
                client.close(timeout=self.timeout)
            except Exception:  # noqa: BLE001 — a scheduler gone mid-close: stopping the loop ends the rest
                pass
        if loop is not None:
            loop.stop(self.timeout)

    def _open(self) -> None:
        try:
            from distributed import Client
        except ImportError:
            raise WeatheringError(f"the cluster address {self.address!r} needs Dask, which is not installed in "
                                  "this Python: pip install distributed into it, or clear the address to run "
                                  "here") from None
        _probe(self.address, self.timeout)
        address, timeout = self.address, self.timeout

        async def open_client():
            # Made on its loop, so this coroutine holds it from the start and closes it on any failure.
            client = Client(address, asynchronous=True, timeout=timeout, set_as_default=False)
            try:
                await asyncio.wait_for(client, timeout)
            except BaseException:
                await client.close(timeout=timeout)
                raise
            return client

        loop = _LoopThread()
        try:
            # From any other thread the Client works synchronously, as Dask's clients on workers do.
            self._client = loop.run(open_client(), 2 * timeout + 5)
        except Exception as exc:  # noqa: BLE001 — whatever Dask raises, the user gets one line and nothing stays open
            loop.stop(timeout)
            why = f"no answer from a scheduler within {timeout:g} s" if isinstance(exc, TimeoutError) else _first_line(exc)
            raise _cannot_connect(self.address, why) from None
        self._loop = loop
        self._executor = self._client.get_executor(pure=False)


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


def _probe(address: str, timeout: float) -> None:
    """Refuse at once an address where nothing listens: Dask's Client retries a refused connection until
    its timeout, so an artist would wait that long to read that no scheduler runs there."""
    host, port = _endpoint(address)
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except socket.gaierror:
        raise _cannot_connect(address, f"the host name {host!r} is not known") from None
    except ConnectionRefusedError:
        raise _cannot_connect(address, f"nothing listens on port {port} there (connection refused)") from None
    except TimeoutError:
        raise _cannot_connect(address, f"no answer within {timeout:g} s") from None
    except OSError as exc:
        raise _cannot_connect(address, exc.strerror or _first_line(exc)) from None


class _LoopThread:
    """An asyncio loop on a thread of its own, for one Client."""

    def __init__(self):
        started = threading.Event()
        self.loop: Optional[asyncio.AbstractEventLoop] = None

        async def main():
            self.loop = asyncio.get_running_loop()
            self._stop = asyncio.Event()
            started.set()
            await self._stop.wait()

        def run():
            try:
                asyncio.run(main())
            finally:
                started.set()

        self._thread = threading.Thread(target=run, name="stone-weathering Dask loop", daemon=True)
        self._thread.start()
        started.wait()

    def run(self, coroutine, timeout: float):
        """The coroutine's result, run on this loop; TimeoutError (the coroutine cancelled) after `timeout`."""
        if self.loop is None:
            coroutine.close()
            raise RuntimeError("the event loop did not start")
        future = asyncio.run_coroutine_threadsafe(coroutine, self.loop)
        try:
            return future.result(timeout)
        except BaseException:
            future.cancel()
            raise

    def stop(self, timeout: float) -> None:
        if self._thread.is_alive() and self.loop is not None:
            self.loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(timeout)


def cluster_executor(address: str, *, lazy: bool = False):
    """(executor, close) for the tiles of a job: a :class:`ClusterExecutor` when an address is given (with
    ``lazy``, connected at the first tile, so a dense job never connects; else now), else (None, a no-op):
    the tiles then run on threads here. A WeatheringError for an address that is not a scheduler's (before
    anything connects), or, when it connects, for one it cannot reach.

    Dask (``distributed``) is not shipped with the extension: Blender's Python must have it installed for
    a cluster to be used, and the message says so.
    """
    address = check_cluster_address(address)
    if not address:
        return None, lambda: None
    executor = ClusterExecutor(address)
    if not lazy:
        try:
            executor.connect()
        except BaseException:
            executor.shutdown()
            raise
    return executor, executor.shutdown


def _ignore_broken_pipes() -> None:
    """Writing to a child killed mid-request must be an EPIPE error, not SIGPIPE's death of this process.

    Python ignores SIGPIPE when it is the program, but Blender embeds it and leaves the default, which
    terminates: a live preview killed while its 1 MB request was still being written took Blender 4.3 down
    (exit -13). Only the main thread may set it; subprocess gives children the default back."""
    if hasattr(signal, "SIGPIPE") and threading.current_thread() is threading.main_thread():
        if signal.getsignal(signal.SIGPIPE) is not signal.SIG_IGN:
            signal.signal(signal.SIGPIPE, signal.SIG_IGN)


class _Child:
    """A child process given its header (it imports the engine at once, then waits for requests), and the
    last lines of its stderr, read for its whole life by a thread of ours."""

    def __init__(self):
        self.process = subprocess.Popen([python_executable(), "-I", "-S", "-c", _CHILD],
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        # The header goes first, alone, so the child can set sys.path before anything needs numpy.
        pickle.dump({"sys_path": list(sys.path), "package": CORE_PACKAGE, "folder": str(CORE_DIR)},
                    self.process.stdin)
        self.process.stdin.flush()
        self.stderr: deque = deque(maxlen=40)
        self.drain = threading.Thread(target=self._read_stderr, daemon=True)
        self.drain.start()

    def _read_stderr(self) -> None:
        for line in iter(self.process.stderr.readline, b""):
            self.stderr.append(line.decode(errors="replace").rstrip("\n"))

    def alive(self) -> bool:
        return self.process.poll() is None


# Children started ahead of their job, their imports (numpy, scipy, scikit-image: about a second) done or
# under way, so a job that takes one starts weathering at once: what a live preview needs. A child that
# answered its job comes back here while fewer than keep_warm's count wait; a job's cancel kills it as any
# child; a spare's parent dying closes its stdin, which ends it.
_spares: list = []
_spares_lock = threading.Lock()
_warm = 0


def keep_warm(count: int) -> None:
    """Keep `count` child processes started ahead of the jobs that will take them (0: none, the spares
    killed); a job taking one starts another in its place."""
    global _warm
    _ignore_broken_pipes()
    with _spares_lock:
        _warm = max(int(count), 0)
        alive = [c for c in _spares if c.alive()]
        while len(alive) > _warm:
            alive.pop().process.kill()
        _spares[:] = alive
    _refill()


def warm_count() -> int:
    """How many spare child processes are kept (keep_warm's count)."""
    return _warm


def _refill() -> None:
    if python_executable() is None:
        return
    with _spares_lock:
        _spares[:] = [c for c in _spares if c.alive()]
        while len(_spares) < _warm:
            try:
                _spares.append(_Child())
            except OSError:
                return


def _take_spare() -> Optional[_Child]:
    with _spares_lock:
        while _spares:
            child = _spares.pop(0)
            if child.alive():
                return child
    return None


def _keep(child: _Child, job: WeatherJob) -> bool:
    """Hand a child that answered `job` back to the spares, if fewer than keep_warm's count wait."""
    with job._lock, _spares_lock:  # a cancel() now must not reach a child another job may take
        if job._cancel.is_set() or not child.alive():
            return False
        _spares[:] = [c for c in _spares if c.alive()]
        if len(_spares) >= _warm:
            return False
        job._process = None
        _spares.append(child)
        return True


def _send_request(stream, inputs, settings, memory_budget=None, cluster="") -> None:
    _send(stream, {
        "settings": dataclasses.asdict(settings),
        "memory_budget": memory_budget,
        "cluster": cluster,
        "inputs": [(item.name, item.vertices, item.triangles, getattr(item, "voxel_size", None),
                    getattr(item, "hint", ""), getattr(item, "point_mask", None),
                    None if getattr(item, "carry", None) is None else item.carry.to_dict()) for item in inputs],
    })


def _warm_up() -> None:
    """Weather a tiny box once, so every module a job imports on first use (scipy's, scikit-image's, edt)
    is loaded before the request comes: a spare child then starts weathering at once."""
    import numpy as np

    corners = np.array([[x, y, z] for x in (0.0, 1.0) for y in (0.0, 1.0) for z in (0.0, 1.0)])
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    try:
        weather_mesh(corners, faces, WeatherSettings(resolution=12, radius=1.0))
    except WeatheringError:
        pass  # only the imports matter


def child_main(stdin, out) -> None:
    """The child process: weather what the parent sent, reporting progress and results on `out`."""
    _warm_up()
    while True:
        try:
            request = _receive(stdin)
        except EOFError:
            return  # the parent closed the pipe: no more jobs
        _answer(request, out)
        if request.get("cluster"):
            return  # its client is closed; the parent waits for this process to end


def _answer(request, out) -> None:
    """Weather one request, reporting progress and results on `out`, ending with 'done' or 'error'."""
    settings = settings_from_dict(request["settings"])
    inputs = request["inputs"]
    close = lambda: None  # noqa: E731
    try:
        executor, close = cluster_executor(request.get("cluster", ""), lazy=True)
        for index, (name, vertices, triangles, voxel_size, hint, point_mask, carry) in enumerate(inputs):
            def progress(fraction, message, index=index, name=name):
                fraction = min(max(float(fraction), 0.0), 1.0)
                _send(out, ("progress", (index + fraction) / len(inputs), f"{name}: {message}"))

            own = settings if voxel_size is None else dataclasses.replace(settings, voxel_size=voxel_size)
            result = weather_input(name, vertices, triangles, own, progress, hint, point_mask, executor=executor,
                                   memory_budget=request.get("memory_budget"))
            _send(out, ("result", index, {f.name: getattr(result, f.name) for f in dataclasses.fields(result)}))
            if carry is not None:
                progress(1.0, "carrying the source's surface data over")
                carried = carry_input(CarryRequest(**carry), result)
                if carried is not None:
                    _send(out, ("carried", index, carried.to_dict()))
            _send(out, ("progress", (index + 1) / len(inputs), f"{name}: done"))
        _send(out, ("done",))
    except (WeatheringError, MemoryError) as e:
        _send(out, ("error", type(e).__name__, str(e) or type(e).__name__))
    except Exception:  # noqa: BLE001 — a bug: its traceback goes to the parent, which raises it
        import traceback

        _send(out, ("error", "RuntimeError", traceback.format_exc()))
    finally:
        close()

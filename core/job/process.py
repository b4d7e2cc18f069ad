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

import dataclasses
import os
import pickle
import struct
import subprocess
import sys
import threading
from collections import deque
from pathlib import Path
from typing import Optional, Sequence

from ..errors import Cancelled, WeatheringError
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

    After it ends, ``results`` holds one ``WeatheredMesh`` per input, or ``error`` the exception that
    stopped it (a ``WeatheringError`` or ``MemoryError`` for the user; anything else is a bug), or
    ``cancelled`` is true.

    memory_budget: bytes a job may use (None: the memory available), which also decides when a job runs
    in tiles; cluster: a Dask scheduler address (``tcp://host:8786``) whose workers run the tiles of a
    tiled job, from the process that weathers (see :func:`cluster_executor`).
    """

    def __init__(self, inputs: Sequence, settings: WeatherSettings,
                 on_progress: Optional[ProgressFn] = None, *, memory_budget: Optional[int] = None,
                 cluster: str = ""):
        self.inputs = list(inputs)
        self.settings = settings
        self.memory_budget = memory_budget
        self.cluster = cluster
        self.results: list[Optional[WeatheredMesh]] = [None] * len(self.inputs)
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
        executor, close = cluster_executor(self.cluster)
        try:
            for index, item in enumerate(self.inputs):
                if self._cancel.is_set():
                    raise Cancelled("cancelled")
                self.results[index] = weather_input(
                    item.name, item.vertices, item.triangles, self._settings_for(item), self._progress_for(index),
                    getattr(item, "hint", ""), getattr(item, "point_mask", None), executor=executor,
                    memory_budget=self.memory_budget)
                self._set_progress((index + 1) / len(self.inputs), f"{item.name}: done")
        finally:
            close()

    def start(self) -> None:
        """Run the job in a child process (in a thread of this one where no interpreter is at hand)."""
        target = self._run_child if python_executable() else self._run_here
        self._thread = threading.Thread(target=target, name="stone-weathering", daemon=True)
        self._thread.start()

    def cancel(self) -> None:
        """Stop now: a child process is killed at once; work in this process stops at its next report."""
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
            self._process = subprocess.Popen(
                [python_executable(), "-I", "-S", "-c", _CHILD],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        except OSError:
            self._process = None
            return self._run_here()
        process = self._process
        if self._cancel.is_set():  # Esc between the start and the launch
            process.kill()
        stderr = deque(maxlen=40)
        drain = threading.Thread(target=lambda: stderr.extend(process.stderr.read().decode(errors="replace")
                                                              .splitlines()), daemon=True)
        drain.start()
        try:
            _send_request(process.stdin, self.inputs, self.settings, self.memory_budget, self.cluster)
            self._read_replies(process.stdout)
        except (BrokenPipeError, EOFError, OSError, pickle.UnpicklingError):
            pass  # the child died; its exit status says how
        finally:
            if process.poll() is None and self._cancel.is_set():
                process.kill()
            try:  # a request cut off by a kill leaves unsent bytes that must not be flushed later
                process.stdin.close()
            except OSError:
                pass
            code = process.wait()
            drain.join(timeout=5)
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


def cluster_executor(address: str):
    """(executor, close) for the tiles of a job: a Dask cluster's (``Client(address).get_executor()``) when
    an address is given, else (None, a no-op): the tiles then run on threads here.

    Dask (``distributed``) is not shipped with the extension: Blender's Python must have it installed for
    a cluster to be used, and the message says so.
    """
    address = (address or "").strip()
    if not address:
        return None, lambda: None
    try:
        from distributed import Client
    except ImportError:
        raise WeatheringError(f"the cluster address {address!r} needs Dask, which is not installed in this "
                              "Python: pip install distributed into it, or clear the address to run here") from None
    try:
        client = Client(address, timeout="20s")
    except (OSError, TimeoutError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise WeatheringError(f"cannot connect to the cluster at {address}: {first}; check the address and "
                              "that its scheduler runs, or clear it to run here") from None
    return client.get_executor(pure=False), client.close


def _send_request(stream, inputs, settings, memory_budget=None, cluster="") -> None:
    # The header goes first, alone, so the child can set sys.path before anything needs numpy.
    pickle.dump({"sys_path": list(sys.path), "package": CORE_PACKAGE, "folder": str(CORE_DIR)}, stream)
    _send(stream, {
        "settings": dataclasses.asdict(settings),
        "memory_budget": memory_budget,
        "cluster": cluster,
        "inputs": [(item.name, item.vertices, item.triangles, getattr(item, "voxel_size", None),
                    getattr(item, "hint", ""), getattr(item, "point_mask", None)) for item in inputs],
    })
    stream.close()


def child_main(stdin, out) -> None:
    """The child process: weather what the parent sent, reporting progress and results on `out`."""
    request = _receive(stdin)
    settings = settings_from_dict(request["settings"])
    inputs = request["inputs"]
    close = lambda: None  # noqa: E731
    try:
        executor, close = cluster_executor(request.get("cluster", ""))
        for index, (name, vertices, triangles, voxel_size, hint, point_mask) in enumerate(inputs):
            def progress(fraction, message, index=index, name=name):
                fraction = min(max(float(fraction), 0.0), 1.0)
                _send(out, ("progress", (index + fraction) / len(inputs), f"{name}: {message}"))

            own = settings if voxel_size is None else dataclasses.replace(settings, voxel_size=voxel_size)
            result = weather_input(name, vertices, triangles, own, progress, hint, point_mask, executor=executor,
                                   memory_budget=request.get("memory_budget"))
            _send(out, ("result", index, {f.name: getattr(result, f.name) for f in dataclasses.fields(result)}))
            _send(out, ("progress", (index + 1) / len(inputs), f"{name}: done"))
        _send(out, ("done",))
    except (WeatheringError, MemoryError) as e:
        _send(out, ("error", type(e).__name__, str(e) or type(e).__name__))
    except Exception:  # noqa: BLE001 — a bug: its traceback goes to the parent, which raises it
        import traceback

        _send(out, ("error", "RuntimeError", traceback.format_exc()))
    finally:
        close()

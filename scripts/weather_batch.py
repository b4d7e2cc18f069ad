"""Weather a batch of mesh files listed in a CSV manifest, on worker processes or a Dask cluster.

    python scripts/weather_batch.py manifest.csv [--workers N] [--scheduler tcp://host:8786] [--force]

The manifest has a header row. ``input`` and ``output`` are required; every other column is an option of the
file command (``scripts/weather_file.py --help``; docs/settings.md), named with ``_`` or ``-``: ``preset``,
``seed``, ``resolution``, ``radius``, ``iterations``, ``material``, ``scale``, ``smoothing``, ``mode``,
``steps``, ``exposure_strength``, ... An empty cell leaves the option unset. ``normal``, ``brick_size`` and
``exposure_direction`` take three numbers separated by spaces, ``mineral`` one or more rows separated by
``;``, the switches (``sequence``, ``permute``, ``accessibility`` ...) true/false. Relative paths are relative
to the manifest's folder.

Each asset is one task: the file command's Blender-free path (trimesh in, ``core.weather_mesh``,
trimesh out) on a ``concurrent.futures`` executor (or, for an asset ``--tiles-from`` voxels across or more
once core tiles a job on an executor, one task per tile on that same executor): worker processes on this machine by default
(``--workers``, default one per core), or a Dask distributed cluster with ``--scheduler`` (its
``Client.get_executor()``; the workers need this checkout's ``scripts/`` folder and its root on their
``PYTHONPATH``, and numpy, scipy, scikit-image, trimesh). A failing asset is reported with its reason and
the others complete (when a worker process dies, the assets its pool took with it run again one by one, so
only the one that kills its worker fails); the exit status is 1 if any asset failed, 2 if the manifest
cannot be used (unreadable, an unknown column, filled cells beyond the header, rows that write one file or
an input; or ``--scheduler`` is not a scheduler's address, or none answers there), else 0.

Re-running skips finished assets. An asset is finished when its output exists and is not older than its
input (with ``sequence``, every step's file). The file command writes each output under a temporary name and
renames it when complete, so an existing output is never a partial one left by a crash. Changing an asset's
options in the manifest does not make its old output unfinished: delete it, or pass ``--force``.

Dask (``distributed``) and the progress bar (``tqdm``) are needed by this script only: they are development
requirements (requirements-dev.txt), not part of the Blender extension, whose zip carries no wheel for
them. Without tqdm the progress is printed one line per asset.
"""
from __future__ import annotations

import csv
import os
import sys
import time
from concurrent.futures import as_completed
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

import weather_file  # noqa: E402  (needs the folder on sys.path)

PROG = "weather_batch.py"
EXIT_FAILED, EXIT_USAGE = 1, 2
# The words that turn a switch of the file command on or off.
TRUE, FALSE = ("1", "true", "yes", "on", "y"), ("0", "false", "no", "off", "n")
# The file command's options as columns (command.options.manifest_columns): which take true/false, which
# several numbers or several mineral rows.
ROW_SEPARATOR = ";"


class ManifestError(Exception):
    pass


def read_manifest(path: Path) -> list[dict]:
    """The manifest's rows as dicts (column → cell, empty cells left out), with their line numbers."""
    try:
        with open(path, newline="", encoding="utf-8-sig") as handle:
            reader = csv.DictReader(handle)
            columns = [c.strip() for c in (reader.fieldnames or [])]
            rows, beyond = [], []
            for row in reader:
                # csv puts the cells beyond the header under None: a value no column names would be lost.
                if any((cell or "").strip() for cell in row.get(None, ())):
                    beyond.append(reader.line_num)
                rows.append({"_line": reader.line_num, **{k.strip(): (v or "").strip() for k, v in row.items()
                                                          if k is not None}})
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ManifestError(f"manifest {path}: cannot be read: {exc}") from None
    if beyond:
        raise ManifestError(f"manifest {path}: {_lines(beyond)} {'has' if len(beyond) == 1 else 'have'} cells "
                            f"beyond the header's {len(columns)} columns ({', '.join(columns)}); name them in the "
                            "header, or remove them")
    missing = [c for c in ("input", "output") if c not in columns]
    if missing:
        raise ManifestError(f"manifest {path}: no {' or '.join(missing)} column; the header row needs "
                            "input and output (then any file-command options)")
    options, _, _ = weather_file.core_modules()
    # The batch's own executor runs the assets: a row cannot ask for another.
    known = set(options.manifest_columns()) - {"workers", "scheduler", "no_blender", "list_presets"}
    unknown = [c for c in columns if c.replace("-", "_") not in known and c not in ("input", "output")]
    if unknown:
        raise ManifestError(f"manifest {path}: unknown column(s) {', '.join(unknown)}; columns are input, "
                            f"output and the file command's options: {', '.join(sorted(known))}")
    if not rows:
        raise ManifestError(f"manifest {path}: no assets listed")
    return rows


def asset_argv(row: dict, folder: Path) -> list[str]:
    """The file command's arguments for one manifest row."""
    empty = [c for c in ("input", "output") if not row.get(c)]
    if empty:  # folder / "" would be the folder itself, refused as a file without an extension
        cells = " and ".join(empty)
        raise ManifestError(f"the {cells} cell{'s are' if len(empty) > 1 else ' is'} empty; every row needs "
                            "an input and an output file")
    argv = [str(folder / row["input"]), str(folder / row["output"])]
    options, _, _ = weather_file.core_modules()
    columns = options.manifest_columns()
    for column, value in row.items():
        if column in ("_line", "input", "output") or value == "":
            continue
        name = column.replace("-", "_")
        flag, kind = columns.get(name, ("--" + name.replace("_", "-"), "value"))
        if kind in ("switch", "negatable"):
            word = value.lower()
            if word not in TRUE + FALSE:
                raise ManifestError(f"{column}: {value!r} is not true or false")
            if word in TRUE:
                argv.append(flag)
            elif kind == "negatable":
                argv.append("--no-" + flag[2:])
        elif kind == "rows":
            for part in (p.strip() for p in value.split(ROW_SEPARATOR) if p.strip()):
                argv += [flag, part]
        elif kind == "numbers":
            argv += [flag, *value.split()]
        elif name == "image_folder":
            argv += [flag, str(folder / value)]
        elif name == "preset" and value.endswith(".py"):
            argv += [flag, str(folder / value)]
        else:
            argv += [flag, value]
    argv.append("--quiet")
    return argv


def _lines(numbers) -> str:
    numbers = sorted(set(numbers))
    if len(numbers) == 1:
        return f"line {numbers[0]}"
    return f"lines {', '.join(map(str, numbers[:-1]))} and {numbers[-1]}"


def _same(path) -> str:
    """A key equal for two names of one file (relative parts, symlinked folders, case where the system
    ignores it)."""
    return os.path.normcase(os.path.realpath(path))


def check_clashes(manifest: Path, assets: list[dict]) -> None:
    """Refuse a manifest whose rows would write one file twice, overwrite an input, or read what another
    row writes: the assets run at once, so which row wins, or what a row reads, would be chance (and a
    re-run would call every such asset finished)."""
    writers, readers = {}, {}
    for asset in assets:
        argv = asset.get("argv")
        if not argv:
            continue
        readers.setdefault(_same(argv[0]), []).append(asset["line"])
        try:
            outputs = expected_outputs(argv)
        except (Exception, SystemExit):  # an unusable row (its run says why): at least its OUTPUT
            outputs = [Path(argv[1])]
        for path in outputs:
            writers.setdefault(_same(path), (path, []))[1].append(asset["line"])
    folder = manifest.resolve().parent
    problems = []
    for key, (path, lines) in writers.items():
        shown = os.path.relpath(path, folder) if Path(path).is_relative_to(folder) else str(path)
        if len(lines) > 1:
            problems.append(f"{_lines(lines)} write the same file {shown}")
        read_by = readers.get(key, [])
        for line in sorted(set(read_by) & set(lines)):
            problems.append(f"line {line} writes its own input {shown}")
        others = sorted(set(read_by) - set(lines))
        if others:
            problems.append(f"{_lines(lines)} {'writes' if len(lines) == 1 else 'write'} {shown}, which "
                            f"{_lines(others)} {'reads' if len(others) == 1 else 'read'}")
    if problems:
        raise ManifestError(f"manifest {manifest}: {'; '.join(problems)}; give every row an output of its own, "
                            "apart from every input (nothing was run)")


def check_row(argv: list[str]) -> None:
    """Refuse a row whose options the file command would refuse, with its one-line message."""
    import contextlib
    import io

    options, _, _ = weather_file.core_modules()
    said = io.StringIO()
    try:
        with contextlib.redirect_stderr(said):
            options.parse_args(argv, PROG)
    except SystemExit:
        raise ManifestError(said.getvalue().strip().split("; usage:")[0].removeprefix(f"{PROG}: error: ")) from None


def expected_outputs(argv: list[str]) -> list[Path]:
    """The files an asset's run writes (step files with --sequence: the preset may set the iterations)."""
    options, _, _ = weather_file.core_modules()
    args = options.parse_args(argv, PROG)
    dst = Path(args.output)
    if not args.sequence:
        return [dst]
    preset = options.read_preset(options.find_preset(args.preset)) if args.preset else None
    values = options.resolve(options.operator_properties(args), preset)
    return options.sequence_paths(dst, values["iterations"])


def finished(argv: list[str]) -> bool:
    """Every output exists and is not older than the input (outputs are renamed into place when whole)."""
    src = Path(argv[0])
    try:
        newest_input = src.stat().st_mtime
        return all(p.is_file() and p.stat().st_size > 0 and p.stat().st_mtime >= newest_input
                   for p in expected_outputs(argv))
    except Exception:  # an unusable row (a missing input or preset) is not finished: running it says why
        return False


def resolution_of(argv: list[str]) -> int:
    """The resolution an asset's options (and preset) give."""
    options, _, _ = weather_file.core_modules()
    args = options.parse_args(argv, PROG)
    preset = options.read_preset(options.find_preset(args.preset)) if args.preset else None
    return int(options.resolve(options.operator_properties(args), preset)["resolution"])


def run_asset(argv: list[str], executor=None) -> dict:
    """One asset: the file command without Blender. Picklable by reference (``weather_batch.run_asset``),
    so process pools and Dask workers import this module, not the driver's. With `executor` (a big asset,
    run from the driver) its tiles go to that executor."""
    started = time.perf_counter()
    try:
        code, error, summary = weather_file.command(argv, prog=PROG, say=lambda *_: None, executor=executor)
    except MemoryError:
        code, error, summary = 4, "ran out of memory; lower the resolution", {"meshes": [], "outputs": []}
    except Exception as exc:  # a bug must fail this asset, not the batch
        code, error, summary = 4, f"{type(exc).__name__}: {exc}", {"meshes": [], "outputs": []}
    if code != 0 and not error:
        error = f"the file command exited with {code}"
    meshes = summary["meshes"]
    return {"code": code, "error": error, "seconds": time.perf_counter() - started,
            "faces": sum(m["faces"] for m in meshes),
            "voxels_before": sum(m["voxels_before"] for m in meshes),
            "voxels_after": sum(m["voxels_after"] for m in meshes),
            "outputs": summary["outputs"], "host": os.uname().nodename if hasattr(os, "uname") else ""}


def make_executor(workers: int | None, scheduler: str | None):
    """(executor, what it is, closer): a Dask cluster's when a scheduler address is given, else worker
    processes (spawned: the progress bar's thread makes fork unsafe, and a fresh worker holds nothing of
    the driver). The file command's own, with one worker per core by default."""
    options, _, _ = weather_file.core_modules()
    try:
        return weather_file.make_executor(options, workers or os.cpu_count() or 1, scheduler)
    except options.Failure as exc:
        raise ManifestError(str(exc)) from None


def check_scheduler(address: str) -> None:
    """Refuse a --scheduler that is not a scheduler's address before the manifest is read or anything runs
    (also when every asset is finished and the batch would not connect)."""
    weather_file.core_modules()
    from core.errors import WeatheringError
    from core.job.process import check_cluster_address

    try:
        check_cluster_address(address)
    except WeatheringError as exc:
        raise ManifestError(f"--scheduler: {exc}") from None


class Progress:
    """A tqdm bar with ETA on stderr, or a line per asset without tqdm (or when quiet, nothing)."""

    def __init__(self, total: int, quiet: bool):
        self.bar = None
        self.quiet = quiet
        self.done, self.total = 0, total
        if quiet:
            return
        try:
            from tqdm import tqdm
        except ImportError:
            return
        self.bar = tqdm(total=total, unit="asset", desc=PROG, file=sys.stderr, dynamic_ncols=True)

    def step(self, label: str) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.set_postfix_str(label[-40:], refresh=False)
            self.bar.update(1)
        elif not self.quiet:
            print(f"{PROG}: [{self.done}/{self.total}] {label}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def summary_table(assets: list[dict]) -> str:
    """One row per asset: status, time, faces, volume kept (the voxels left of the voxelised stone)."""
    header = ("asset", "status", "time s", "faces", "volume kept")
    rows = []
    for a in assets:
        r = a.get("result") or {}
        kept = (f"{100.0 * r['voxels_after'] / r['voxels_before']:.1f} %"
                if r.get("voxels_before") else "")
        rows.append((a["name"], a["status"], f"{r['seconds']:.2f}" if "seconds" in r else "",
                     str(r["faces"]) if r.get("faces") else "", kept))
    widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(header)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths)),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(c.rjust(w) if i >= 2 else c.ljust(w) for i, (c, w) in enumerate(zip(row, widths)))
              for row in rows]
    failed = [a for a in assets if a["status"] == "FAILED"]
    if failed:
        lines.append("")
        # A row without an output is named by its line, which its reason starts with already.
        lines += [a["reason"] if a["reason"].startswith(f"{a['name']}:") else f"{a['name']}: {a['reason']}"
                  for a in failed]
    return "\n".join(lines)


DIED = "its worker process died (out of memory, or killed) while weathering it; lower its resolution"


def run_batch(manifest: Path, *, workers=None, scheduler=None, force=False, quiet=False, executor=None,
              tiles_from: int = 512, new_executor=None) -> tuple[int, list]:
    """(exit code, assets) of a whole manifest; `executor` (any concurrent.futures.Executor) overrides
    --workers / --scheduler; `new_executor(workers) -> (executor, what, close)` makes the batch's own
    (default: make_executor).

    An asset is one task on the executor. When core.job.run tiles a job on an executor, an asset at
    `tiles_from` voxels across or more is run from here instead, its tiles going to the same executor,
    so one big asset spreads over every worker while the small ones keep theirs busy."""
    if scheduler:
        check_scheduler(scheduler)
    folder = manifest.resolve().parent
    rows = read_manifest(manifest)
    assets = []
    for row in rows:
        name = row.get("output") or f"line {row['_line']}"
        asset = {"name": name, "line": row["_line"], "status": "", "reason": "", "result": None}
        try:
            asset["argv"] = asset_argv(row, folder)
            check_row(asset["argv"])
        except ManifestError as exc:
            asset.update(status="FAILED", reason=f"line {row['_line']}: {exc}")
        assets.append(asset)
    check_clashes(manifest, assets)
    todo = []
    for asset in assets:
        if asset["status"]:
            continue
        if not force and finished(asset["argv"]):
            asset["status"] = "skipped"
        else:
            todo.append(asset)
    close = None
    new_executor = new_executor or (lambda count: make_executor(count, scheduler))
    if todo and executor is None:
        executor, what, close = new_executor(workers)
        if not quiet:
            print(f"{PROG}: {len(todo)} asset(s) to weather on {what}; "
                  f"{len(assets) - len(todo)} finished or refused", file=sys.stderr, flush=True)
    progress = Progress(len(assets), quiet)
    for asset in assets:
        if asset["status"]:
            progress.step(f"{asset['name']} {asset['status']}")

    def record(asset, result):
        asset["result"] = result
        if result["code"] == 0:
            asset["status"] = "done"
        else:
            asset.update(status="FAILED", reason=result["error"])
        progress.step(f"{asset['name']} {asset['status']}")

    if todo:
        from concurrent.futures import BrokenExecutor, ThreadPoolExecutor

        big = []
        for asset in todo:
            try:
                if resolution_of(asset["argv"]) >= tiles_from:
                    big.append(asset)
            except (Exception, SystemExit):  # its run says what is wrong with it
                pass
        # The big assets' drivers: threads here that hand their tiles to the executor and wait for them.
        drivers = ThreadPoolExecutor(max_workers=max(1, len(big)))
        broken = []
        try:
            futures = {executor.submit(run_asset, asset["argv"]): asset for asset in todo if asset not in big}
            futures.update({drivers.submit(run_asset, asset["argv"], executor): asset for asset in big})
            for future in as_completed(futures):
                asset = futures[future]
                try:
                    result = future.result()
                except BrokenExecutor:
                    if close is not None:  # our own pool: one worker's death broke it for every asset queued
                        broken.append(asset)
                        continue
                    result = {"code": -1, "error": DIED}
                except Exception as exc:  # the cluster went away, or Dask gave up on a worker (KilledWorker)
                    result = {"code": -1, "error": f"the worker failed: {type(exc).__name__}: {exc}"}
                record(asset, result)
        finally:
            drivers.shutdown(wait=True)
            if close is not None:
                close()
        try:
            # Each asset a dead pool took with it runs again in a pool of its own, so the one whose worker
            # dies (out of memory, killed) fails alone and the others complete.
            if broken and not quiet:
                print(f"\n{PROG}: a worker process died; {len(broken)} asset(s) it took with it run again one "
                      "by one", file=sys.stderr, flush=True)
            for asset in broken:
                alone, _, close_alone = new_executor(1)
                try:
                    record(asset, alone.submit(run_asset, asset["argv"]).result())
                except BrokenExecutor:
                    record(asset, {"code": -1, "error": DIED})
                except Exception as exc:
                    record(asset, {"code": -1, "error": f"the worker failed: {type(exc).__name__}: {exc}"})
                finally:
                    close_alone()
        finally:
            progress.close()
    else:
        progress.close()
    code = EXIT_FAILED if any(a["status"] == "FAILED" for a in assets) else 0
    return code, assets


def main(argv=None) -> int:
    options, _, _ = weather_file.core_modules()
    parser = options.OneLineParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                   synopsis="MANIFEST [--workers N | --scheduler ADDRESS] [--force]")
    parser.add_argument("manifest", help="CSV with input, output and file-command option columns")
    parser.add_argument("--workers", type=int, help="worker processes on this machine (default: one per core)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="a Dask distributed scheduler (tcp://host:8786): run the assets on its workers")
    parser.add_argument("--force", action="store_true", help="weather every asset, finished or not")
    parser.add_argument("--tiles-from", type=int, default=512, metavar="RESOLUTION",
                        help="assets this many voxels across or more run in tiles spread over the workers "
                             "(once core tiles on an executor; default 512)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar; the summary and errors only")
    args = parser.parse_args(argv)
    try:
        options.check_executor_options(args)  # the file command's rule and words, before the manifest is read
    except options.Failure as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr, flush=True)
        return EXIT_USAGE
    manifest = Path(args.manifest)
    try:
        code, assets = run_batch(manifest, workers=args.workers, scheduler=args.scheduler, force=args.force,
                                 quiet=args.quiet, tiles_from=args.tiles_from)
    except ManifestError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr, flush=True)
        return EXIT_USAGE
    print(summary_table(assets), flush=True)
    failed = sum(a["status"] == "FAILED" for a in assets)
    done = sum(a["status"] == "done" for a in assets)
    skipped = sum(a["status"] == "skipped" for a in assets)
    print(f"{PROG}: {done} weathered, {skipped} skipped (finished), {failed} failed", flush=True)
    return code


if __name__ == "__main__":
    # Workers unpickle run_asset as weather_batch.run_asset: import this file under that name first.
    import weather_batch

    sys.exit(weather_batch.main())

"""Set up and run the project with nothing but Python (3.11 and 3.13) and the package registries.

    python3.11 scripts/dev.py demo [main-job options]   the paper's experiments, rendered (newest Blender)
    python3.11 scripts/dev.py test [pytest options]     the suite on every Blender line users run:
                                                        all of it on the newest (bpy 5.3, Python 3.13)
                                                        and on the oldest LTS (bpy 4.2, numpy 1.26), the
                                                        Blender tests again on 5.2 LTS and 5.0
    python3.11 scripts/dev.py test --real-blender       ... and then scripts/real_blender: Debian's
                                                        Blender binary, headless and in a window
    python3.11 scripts/dev.py build [--offline]         the extension's zips in dist/ (one per platform),
                                                        built by scripts/build_extension.py with the
                                                        newest line's venv, which has the bpy module

Any python3 from 3.9 on may run this script: it finds the 3.11 and 3.13 interpreters itself.

Each Blender line gets its own venv beside the checkout (.venv-bpy53, .venv-bpy52, .venv-bpy50,
.venv-bpy42), made on first use from the matching Python and requirements-dev.txt, reused after.
"""
from __future__ import annotations

import glob
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Line:
    """One Blender line as users run it: its Python, its bpy, and the numpy that Blender bundles."""

    name: str
    python: str
    bpy: str
    numpy: str
    tests: tuple[str, ...]


# Newest first: it runs the whole suite and the demo. 4.2 runs the whole suite too, so core is tested on
# numpy 1.26 as well as on numpy 2; 5.2 takes numpy's oldest version bpy 5.2 accepts, 5.3 its newest.
LINES = (
    Line("5.3", "3.13", "bpy==5.3.1", "numpy==2.5.5", ("tests",)),
    Line("5.2", "3.13", "bpy==5.2.4", "numpy==2.2.6", ("tests/blender",)),
    Line("5.0", "3.11", "bpy==5.0.1", "numpy==1.26.4", ("tests/blender",)),
    Line("4.2", "3.11", "bpy==4.2.23", "numpy==1.26.4", ("tests",)),
)
NEWEST = LINES[0]


def find_python(version: str) -> str | None:
    """An interpreter for `version` ("3.13"): this one, PATH, or where pyenv, uv, asdf or the Windows
    launcher put it; STONE_WEATHERING_PYTHON<major><minor> overrides."""
    override = os.environ.get("STONE_WEATHERING_PYTHON" + version.replace(".", ""))
    home = Path.home()
    candidates = [override] if override else []
    if f"{sys.version_info[0]}.{sys.version_info[1]}" == version:
        candidates.append(sys.executable)
    candidates += [shutil.which(f"python{version}")]
    for pattern in (f"{home}/.pyenv/versions/{version}*/bin/python{version}",
                    f"{home}/.local/share/uv/python/cpython-{version}*/bin/python{version}",
                    f"{home}/.asdf/installs/python/{version}*/bin/python{version}",
                    f"/usr/local/bin/python{version}", f"/usr/bin/python{version}",
                    f"/opt/homebrew/bin/python{version}"):
        candidates += sorted(glob.glob(pattern), reverse=True)
    if os.name == "nt" and shutil.which("py"):
        found = subprocess.run(["py", f"-{version}", "-c", "import sys; print(sys.executable)"],
                               capture_output=True, text=True)
        candidates.append(found.stdout.strip() if found.returncode == 0 else None)
    for exe in filter(None, candidates):
        # A pyenv shim answers for every version, so ask the interpreter itself.
        probe = subprocess.run([exe, "-c", "import sys; print('%d.%d' % sys.version_info[:2])"],
                               capture_output=True, text=True)
        if probe.returncode == 0 and probe.stdout.strip() == version:
            return exe
    return None


class Missing(Exception):
    pass


def venv_path(line: Line) -> Path:
    venv = ROOT / f".venv-bpy{line.name.replace('.', '')}"
    return venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def venv_python(line: Line) -> Path:
    python = venv_path(line)
    venv = python.parent.parent
    stamp = venv / "requirements.stamp"
    wanted = "\n".join((line.python, line.bpy, line.numpy, (ROOT / "requirements-dev.txt").read_text()))
    if python.exists() and stamp.exists() and stamp.read_text() == wanted:
        return python
    if not python.exists():
        base = find_python(line.python)
        if base is None:
            raise Missing(
                f"Blender {line.name} runs Python {line.python}, and no python{line.python} was found on "
                "PATH, in ~/.pyenv, ~/.local/share/uv or ~/.asdf. Install it (for example "
                f"`pyenv install {line.python}` or `uv python install {line.python}`) or point "
                f"STONE_WEATHERING_PYTHON{line.python.replace('.', '')} at it.")
        print(f"[dev] creating {venv.name} with {base}", flush=True)
        subprocess.run([base, "-m", "venv", str(venv)], check=True)
    print(f"[dev] installing {line.bpy}, {line.numpy} and requirements-dev.txt into {venv.name}", flush=True)
    subprocess.run([str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check", line.bpy,
                    line.numpy, "-r", str(ROOT / "requirements-dev.txt")], check=True)
    stamp.write_text(wanted)
    return python


def run(cmd, env=None) -> int:
    print("[dev] " + " ".join(str(c) for c in cmd), flush=True)
    return subprocess.run([str(c) for c in cmd], cwd=ROOT, env=env).returncode


def lint(python: Path) -> int:
    return run([python, "-m", "ruff", "check", "."])


def test(rest: list[str]) -> int:
    real_blender = "--real-blender" in rest
    rest = [a for a in rest if a != "--real-blender"]
    # Under the test command a skip that hides a broken set-up (no bpy, no package index) is a failure.
    env = dict(os.environ, STONE_WEATHERING_STRICT="1")
    started = time.monotonic()
    # Say every missing interpreter before downloading anything (a venv is 0.5 GB of wheels).
    missing = sorted({line.python for line in LINES if not venv_path(line).exists() and find_python(line.python) is None})
    if missing:
        raise Missing(f"the test command needs Python {' and '.join(missing)} and found no "
                      f"{', '.join('python' + v for v in missing)} on PATH, in ~/.pyenv, ~/.local/share/uv or "
                      f"~/.asdf. Install it (for example `uv python install {missing[0]}` or `pyenv install "
                      f"{missing[0]}`) or point STONE_WEATHERING_PYTHON{missing[0].replace('.', '')} at it.")
    pythons = {line: venv_python(line) for line in LINES}
    outcomes = [("ruff", lint(pythons[NEWEST]))]
    for line in LINES:
        t0 = time.monotonic()
        code = run([pythons[line], "-m", "pytest", *line.tests, *rest], env=env)
        outcomes.append((f"bpy {line.name} (Python {line.python}, {line.numpy}) in {time.monotonic() - t0:.0f} s", code))
    if real_blender:
        outcomes.append(("real Blender", run([pythons[NEWEST], ROOT / "scripts" / "real_blender"], env=env)))
    for label, code in outcomes:
        # pytest's exit 5 means it collected nothing: a suite that ran no test has not passed.
        print(f"[dev] {label}: {'passed' if code == 0 else f'FAILED (exit {code})'}")
    print(f"[dev] the test command took {time.monotonic() - started:.0f} s", flush=True)
    return 0 if all(code == 0 for _, code in outcomes) else 1


def main(argv) -> int:
    if not argv or argv[0] not in ("demo", "test", "build"):
        print(__doc__)
        return 2
    command, rest = argv[0], argv[1:]
    try:
        if command == "demo":
            return run([venv_python(NEWEST), ROOT / "scripts" / "main_job.py", *rest])
        if command == "build":
            # build_extension.py needs bpy (it runs the extension tool that ships inside it).
            return run([venv_python(NEWEST), ROOT / "scripts" / "build_extension.py", *rest])
        return test(rest)
    except Missing as e:
        print(f"[dev] {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""Build the Stone Weathering extension: one validated zip per platform in dist/.

    python scripts/build_extension.py                  # fetch wheels if missing, build, validate
    python scripts/build_extension.py --offline        # never touch the network (wheels/ must be filled)
    python scripts/build_extension.py --lock           # after changing requirements-wheels.txt

Run it with a Python that has the `bpy` module installed (e.g. .venv-bpy50/bin/python): the
extension CLI (`blender_ext.py`) shipped inside bpy does the build and the validation, and the
valid tag list comes from the same place.

Steps:
1. Read the pins in requirements-wheels.txt and the platforms in blender_manifest.toml.
2. For each platform and each Python line in PYTHON_VERSIONS, reuse the wheels already in wheels/
   (checked against the sha256 hashes in requirements-wheels.txt) or fetch them with
   `pip download --only-binary=:all: --no-deps --python-version <3.11|3.13> --platform <tag>`.
3. Check that the manifest's `wheels = [...]` list is exactly that set of files
   (`--lock` rewrites the list and the hashes instead).
4. `blender_ext.py build --split-platforms`, then `blender_ext.py validate` on every zip, then
   our own check of each zip's file list (no tests/docs/dev files, exactly that platform's wheels,
   for every Python line).
"""
from __future__ import annotations

import argparse
import hashlib
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python < 3.11
    tomllib = None

ROOT = Path(__file__).resolve().parent.parent
MANIFEST = ROOT / "blender_manifest.toml"
REQUIREMENTS = ROOT / "requirements-wheels.txt"
WHEELS_DIR = ROOT / "wheels"
DIST_DIR = ROOT / "dist"

# Every CPython that a supported Blender runs (blender_version_min 4.2.0, max 5.4.0 exclusive): 4.2 to 5.0
# embed 3.11; 5.1, 5.2 LTS and 5.3 embed 3.13, and so does Debian 13's blender 4.3 (the system Python).
# Each platform's zip carries the wheels of every line: Blender unpacks only those whose tag matches the
# running interpreter (bl_pkg/bl_extension_ops.py, _extensions_wheel_filter_for_this_system), and accepts
# the extension when its version is among those of all the listed wheels (python_versions_from_wheels).
PYTHON_VERSIONS = ("3.11", "3.13")

# pip `--platform` tags per Blender platform, most preferred first. pip also accepts older tags
# of the same family (lower glibc / lower macOS), so each entry is the *newest* OS we allow:
# - linux: glibc 2.28 is Blender 4.2's own floor.
# - macos-arm64: macOS 12 (scipy has no cp311 or cp313 arm64 wheel for macOS 11).
# - macos-x64: macOS 11, Blender 4.2's floor. Blender 5.0 and later have no Intel build, so the cp313
#   wheels of this zip serve only a Blender built from source on 3.13; they are shipped anyway so that
#   every platform in the manifest has both lines.
PIP_PLATFORMS: dict[str, tuple[str, ...]] = {
    "windows-x64": ("win_amd64",),
    "linux-x64": ("manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64"),
    "macos-arm64": ("macosx_12_0_arm64",),
    "macos-x64": ("macosx_11_0_x86_64",),
}

# Paths that must never end up in a zip (checked after the build, on top of paths_exclude_pattern).
FORBIDDEN_TOP_LEVEL = {
    "tests", "benchmarks", "scripts", "docs", "dist", "build", "out", "wheels_cache",
    "pytest.ini", "requirements-wheels.txt",
}


class BuildError(RuntimeError):
    pass


# ----------------------------------------------------------------------------------------------
# Requirements and wheel file names

def normalise(name: str) -> str:
    """PEP 503 normalised project name; wheel file names use the `_` form of it."""
    return re.sub(r"[-_.]+", "-", name).lower()


@dataclass
class Requirement:
    name: str
    version: str
    hashes: list[str] = field(default_factory=list)

    @property
    def spec(self) -> str:
        return f"{self.name}=={self.version}"


def read_requirements(path: Path = REQUIREMENTS) -> list[Requirement]:
    """Parse `name==version [--hash=sha256:...]...` lines (with `\\` continuations and comments)."""
    text = re.sub(r"\\\n", " ", path.read_text(encoding="utf-8"))
    requirements = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.split()
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==([A-Za-z0-9.+!_-]+)", tokens[0])
        if m is None:
            raise BuildError(f"{path.name}: expected an exact pin `name==version`, found {tokens[0]!r}")
        hashes = []
        for token in tokens[1:]:
            if not token.startswith("--hash=sha256:"):
                raise BuildError(f"{path.name}: unsupported option {token!r} for {tokens[0]}")
            hashes.append(token[len("--hash=sha256:"):])
        requirements.append(Requirement(m.group(1), m.group(2), hashes))
    if not requirements:
        raise BuildError(f"{path.name} lists no wheels")
    return requirements


def write_requirements(requirements: list[Requirement], path: Path = REQUIREMENTS) -> None:
    """Rewrite the pins with their hashes, keeping the leading comment block."""
    header = []
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("#") or not line.strip():
            header.append(line)
        else:
            break
    out = list(header)
    for req in requirements:
        if req.hashes:
            out.append(f"{req.spec} \\")
            hashes = sorted(set(req.hashes))
            for i, digest in enumerate(hashes):
                out.append(f"    --hash=sha256:{digest}" + (" \\" if i < len(hashes) - 1 else ""))
        else:
            out.append(req.spec)
    path.write_text("\n".join(out) + "\n", encoding="utf-8")


@dataclass(frozen=True)
class WheelName:
    filename: str
    project: str  # normalised
    version: str
    python_tag: str
    abi_tag: str
    platform_tag: str

    @classmethod
    def parse(cls, filename: str) -> "WheelName":
        stem = filename[:-4] if filename.endswith(".whl") else filename
        parts = stem.split("-")
        if len(parts) not in (5, 6):
            raise BuildError(f"not a wheel file name: {filename!r}")
        return cls(filename, normalise(parts[0]), parts[1], parts[-3], parts[-2], parts[-1])

    def matches(self, req: Requirement) -> bool:
        return self.project == normalise(req.name) and self.version == req.version

    def blender_platforms(self) -> set[str] | None:
        """Blender platforms this wheel serves; None means all (pure Python)."""
        if self.platform_tag == "any":
            return None
        found = set()
        for tag in self.platform_tag.split("."):
            if tag.startswith("win") and tag.endswith("amd64"):
                found.add("windows-x64")
            elif ("linux" in tag) and tag.endswith("x86_64"):
                found.add("linux-x64")
            elif tag.startswith("macosx"):
                if tag.endswith(("arm64", "universal2")):
                    found.add("macos-arm64")
                if tag.endswith(("x86_64", "universal2", "intel")):
                    found.add("macos-x64")
        return found

    def serves(self, platform: str) -> bool:
        platforms = self.blender_platforms()
        return platforms is None or platform in platforms

    @property
    def is_pure(self) -> bool:
        return self.platform_tag == "any"

    def serves_python(self, version: str) -> bool:
        """Whether Blender running CPython `version` ("3.13") unpacks this wheel.

        The same rule as Blender's own filter (bl_extension_ops._extensions_wheel_filter_for_this_system,
        unchanged from 4.2 to 5.3): `pyN` matches the major version, `cpNM`/`pyNM` only that exact
        version, unless the ABI is stable (`abi3`), which also serves every later minor version.
        """
        current = tuple(int(part) for part in version.split(".")[:2])
        stable = any(tag.startswith("abi") and tag[3:].isdigit() and int(tag[3:]) == current[0]
                     for tag in self.abi_tag.split("."))
        for tag in self.python_tag.split("."):
            m = re.fullmatch(r"(?:cp|py)(\d)(\d*)", tag)
            if m is None:
                continue
            major = int(m.group(1))
            if not m.group(2):
                if major == current[0]:
                    return True
                continue
            tagged = (major, int(m.group(2)))
            if tagged == current or (stable and tagged[0] == current[0] and tagged <= current):
                return True
        return False


def sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# ----------------------------------------------------------------------------------------------
# Manifest

def read_manifest(path: Path = MANIFEST) -> dict:
    if tomllib is None:
        raise BuildError("Python 3.11+ is needed (tomllib)")
    with open(path, "rb") as fh:
        return tomllib.load(fh)


WHEELS_BLOCK = re.compile(r"^wheels\s*=\s*\[[^\]]*\]", re.MULTILINE)


def write_manifest_wheels(filenames: list[str], path: Path = MANIFEST) -> None:
    text = path.read_text(encoding="utf-8")
    block = "wheels = [\n" + "".join(f'  "./wheels/{name}",\n' for name in filenames) + "]"
    if WHEELS_BLOCK.search(text):
        text = WHEELS_BLOCK.sub(lambda _m: block, text, count=1)
    else:
        # Top-level keys must come before the first [table].
        m = re.search(r"^\[", text, re.MULTILINE)
        at = m.start() if m else len(text)
        text = text[:at].rstrip("\n") + "\n\n" + block + "\n\n" + text[at:]
    path.write_text(text, encoding="utf-8")
    if sorted(Path(w).name for w in read_manifest(path).get("wheels", [])) != sorted(filenames):
        raise BuildError("internal error: the rewritten manifest does not list the expected wheels")


# ----------------------------------------------------------------------------------------------
# Wheels

def wheel_serves(name: str, req: Requirement, platform: str, python: str) -> bool:
    wheel = WheelName.parse(name)
    return wheel.matches(req) and wheel.serves(platform) and wheel.serves_python(python)


def wheels_for_platform_from_cache(
    requirements: list[Requirement], platform: str, python: str, candidates: list[str],
    check_hashes: bool,
) -> list[str] | None:
    """The cached wheel for every requirement on `platform` and CPython `python`, or None if any is
    missing."""
    chosen = []
    for req in requirements:
        hits = [
            name for name in candidates
            if (WHEELS_DIR / name).is_file() and wheel_serves(name, req, platform, python)
        ]
        if len(hits) != 1:
            return None
        if check_hashes and req.hashes and sha256(WHEELS_DIR / hits[0]) not in req.hashes:
            print(f"  {hits[0]}: sha256 does not match requirements-wheels.txt, not using it")
            return None
        chosen.append(hits[0])
    return chosen


def pip_download(
    requirements: list[Requirement], platform: str, python: str, use_hashes: bool,
) -> list[str]:
    """Download the wheels for one platform and Python line into wheels/; return their file names."""
    tags = PIP_PLATFORMS.get(platform)
    if tags is None:
        raise BuildError(f"no pip platform tags known for Blender platform {platform!r}")
    WHEELS_DIR.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"wheels-{platform}-py{python}-") as tmp:
        req_file = Path(tmp) / "requirements.txt"
        lines = []
        for req in requirements:
            hashes = " ".join(f"--hash=sha256:{h}" for h in req.hashes) if use_hashes else ""
            lines.append(f"{req.spec} {hashes}".strip())
        req_file.write_text("\n".join(lines) + "\n", encoding="utf-8")
        out = Path(tmp) / "out"
        cmd = [
            sys.executable, "-m", "pip", "download",
            "--disable-pip-version-check", "--no-input", "--quiet",
            "--only-binary=:all:", "--no-deps",
            "--python-version", python, "--implementation", "cp",
            *[arg for tag in tags for arg in ("--platform", tag)],
            "--dest", str(out), "-r", str(req_file),
        ]
        if use_hashes and all(req.hashes for req in requirements):
            cmd.append("--require-hashes")
        print(f"  pip download for {platform}, Python {python} ({', '.join(tags)})")
        result = subprocess.run(cmd, capture_output=True, text=True)
        if result.returncode != 0:
            hint = "(Needs access to the package index; with wheels/ already filled use --offline.)"
            if "DO NOT MATCH THE HASHES" in result.stderr:
                hint = ("(The hashes in requirements-wheels.txt are for other files: after changing a pin "
                        "run `python scripts/build_extension.py --lock`.)")
            raise BuildError(f"pip download failed for {platform}, Python {python}:\n"
                             f"{result.stdout}{result.stderr}\n{hint}")
        names = sorted(p.name for p in out.glob("*.whl"))
        for name in names:
            shutil.copy2(out / name, WHEELS_DIR / name)
    # pip may have taken a wheel Blender would not unpack on this line (a tag it does not parse):
    # a zip that installs but lacks a module is worse than a failed build.
    missing = [r.spec for r in requirements
               if not any(wheel_serves(n, r, platform, python) for n in names)]
    if missing:
        raise BuildError(
            f"pip downloaded no usable wheel for {missing} on {platform}, Python {python}: {names}")
    return names


def collect_wheels(
    requirements: list[Requirement], platforms: list[str], manifest_wheels: list[str], *,
    offline: bool, lock: bool,
) -> dict[str, list[str]]:
    """platform -> wheel file names in wheels/ for that platform, every Python line (pure-Python
    wheels, which serve both, once)."""
    per_platform = {}
    cached = sorted(p.name for p in WHEELS_DIR.glob("*.whl")) if WHEELS_DIR.is_dir() else []
    for platform in platforms:
        names: set[str] = set()
        for python in PYTHON_VERSIONS:
            # Prefer what the manifest already names, so the build is reproducible and offline-able.
            chosen = None if lock else wheels_for_platform_from_cache(
                requirements, platform, python, manifest_wheels, check_hashes=True)
            if chosen is None and offline:
                chosen = wheels_for_platform_from_cache(
                    requirements, platform, python, cached, check_hashes=True)
                if chosen is None:
                    raise BuildError(
                        f"--offline: wheels/ lacks (or has corrupt) wheels for {platform}, Python {python}; "
                        "run once with network")
            if chosen is None:
                chosen = pip_download(requirements, platform, python, use_hashes=not lock)
            else:
                print(f"  {platform}, Python {python}: using cached wheels")
            names.update(chosen)
        per_platform[platform] = sorted(names)
    return per_platform


# ----------------------------------------------------------------------------------------------
# Extension CLI

def find_blender_ext() -> tuple[Path, Path | None]:
    """(blender_ext.py, tags.py or None) from the installed `bpy` module, without importing bpy."""
    override = os.environ.get("BLENDER_EXT_CLI")
    if override:
        return Path(override), None
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.origin:
        raise BuildError(
            f"{sys.executable} has no `bpy` module; run this with e.g. .venv-bpy50/bin/python "
            "or set BLENDER_EXT_CLI to a blender_ext.py"
        )
    bpy_dir = Path(spec.origin).parent
    hits = sorted(bpy_dir.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not hits:
        raise BuildError(f"blender_ext.py not found under {bpy_dir}")
    cli = hits[-1]
    tags = cli.parents[3] / "modules" / "_bpy_internal" / "extensions" / "tags.py"
    return cli, (tags if tags.is_file() else None)


def run_cli(cli: Path, *args: str) -> str:
    cmd = [sys.executable, str(cli), *args]
    result = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    output = (result.stdout + result.stderr).strip()
    if result.returncode != 0 or "FATAL_ERROR" in output or "ERROR:" in output:
        raise BuildError(f"{' '.join(args[:1])} failed:\n{output}")
    return output


def check_zip(zip_path: Path, platform: str, expected_wheels: list[str]) -> list[str]:
    """Our own content check on top of `blender_ext.py validate`; returns the member names."""
    with zipfile.ZipFile(zip_path) as zf:
        names = zf.namelist()
        bad = zf.testzip()
    if bad is not None:
        raise BuildError(f"{zip_path.name}: corrupt member {bad}")
    problems = []
    for name in names:
        top = name.split("/", 1)[0]
        base = name.rsplit("/", 1)[-1]
        if top in FORBIDDEN_TOP_LEVEL or top.startswith(".") or "__pycache__" in name.split("/"):
            problems.append(name)
        elif name.endswith((".pyc", ".md")) or base.startswith(".") or base == "conftest.py":
            problems.append(name)
        elif top == "wheels" and base not in expected_wheels:
            problems.append(name)
    if problems:
        raise BuildError(f"{zip_path.name} contains files it should not: {problems}")
    for required in ("blender_manifest.toml", "__init__.py"):
        if required not in names:
            raise BuildError(f"{zip_path.name} lacks {required}")
    have_wheels = sorted(n.split("/", 1)[1] for n in names if n.startswith("wheels/"))
    if have_wheels != sorted(expected_wheels):
        raise BuildError(f"{zip_path.name}: wheels {have_wheels} != expected {sorted(expected_wheels)}")
    return names


# ----------------------------------------------------------------------------------------------

def build(
    *, offline: bool = False, lock: bool = False,
    output_dir: Path = DIST_DIR, quiet: bool = False,
) -> list[Path]:
    """Fetch wheels, build and validate; return the zips made. Importable for the tests."""
    say = (lambda *a: None) if quiet else print
    manifest = read_manifest()
    ext_id, version = manifest["id"], manifest["version"]
    all_platforms = list(manifest.get("platforms") or [])
    if not all_platforms:
        raise BuildError("blender_manifest.toml declares no platforms")
    if not (ROOT / "__init__.py").is_file():
        raise BuildError("no __init__.py at the repository root: the add-on package is missing")

    requirements = read_requirements()
    manifest_wheels = [Path(w).name for w in manifest.get("wheels") or []]
    for w in manifest.get("wheels") or []:
        if not w.startswith("./wheels/"):
            raise BuildError(f"manifest wheel {w!r} must live in ./wheels/")

    say(f"wheels for {', '.join(all_platforms)}:")
    per_platform = collect_wheels(
        requirements, all_platforms, manifest_wheels, offline=offline, lock=lock)
    expected = sorted({name for names in per_platform.values() for name in names})

    if lock:
        by_req = {normalise(r.name): r for r in requirements}
        for r in requirements:
            r.hashes = []
        for name in expected:
            by_req[WheelName.parse(name).project].hashes.append(sha256(WHEELS_DIR / name))
        write_requirements(requirements)
        write_manifest_wheels(expected)
        say(f"locked {len(expected)} wheels into {MANIFEST.name} and {REQUIREMENTS.name}")
        manifest = read_manifest()
    elif sorted(manifest_wheels) != expected:
        extra = sorted(set(manifest_wheels) - set(expected))
        missing = sorted(set(expected) - set(manifest_wheels))
        raise BuildError(
            "blender_manifest.toml `wheels` does not match requirements-wheels.txt\n"
            f"  listed but not resolved: {extra}\n  resolved but not listed: {missing}\n"
            "Run `python scripts/build_extension.py --lock` after changing the pins."
        )

    cli, tags = find_blender_ext()
    tag_args = [f"--valid-tags={tags}"] if tags else []
    say(f"extension CLI: {cli}")

    output_dir.mkdir(parents=True, exist_ok=True)
    zips = {p: output_dir / f"{ext_id}-{version}-{p.replace('-', '_')}.zip" for p in all_platforms}
    for z in zips.values():
        if z.exists():
            z.unlink()
    say("building ...")
    run_cli(cli, "build", "--split-platforms", "--source-dir", str(ROOT),
            "--output-dir", str(output_dir), *tag_args)

    made = []
    for platform, zip_path in zips.items():
        if not zip_path.is_file():
            raise BuildError(f"the build did not produce {zip_path}")
        run_cli(cli, "validate", str(zip_path), *tag_args)
        names = check_zip(zip_path, platform, per_platform[platform])
        made.append(zip_path)
        say(f"  {zip_path.relative_to(ROOT) if zip_path.is_relative_to(ROOT) else zip_path}"
            f"  {zip_path.stat().st_size / 1e6:.1f} MB, {len(names)} files, "
            f"wheels: {', '.join(per_platform[platform])}")
    return made


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--offline", action="store_true",
                        help="do not run pip; use the wheels already in wheels/")
    parser.add_argument("--lock", action="store_true",
                        help="re-resolve the pins, rewrite the manifest's wheels list and the hashes")
    parser.add_argument("--output-dir", type=Path, default=DIST_DIR, help="default: dist/")
    args = parser.parse_args(argv)
    try:
        made = build(offline=args.offline, lock=args.lock,
                     output_dir=args.output_dir.resolve())
    except BuildError as ex:
        print(f"error: {ex}", file=sys.stderr)
        return 1
    print(f"made {len(made)} zip(s):")
    for z in made:
        print(f"  {z}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

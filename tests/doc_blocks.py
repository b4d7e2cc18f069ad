"""README.md and docs/ read as the docs tests read them: fenced blocks, inline code, the `--flags` and the
operator and scene property names they use, and what exists in the code to check them against.

Markers (an HTML comment on its own line, invisible on GitHub):

- ``<!-- runnable -->`` on the line before a fence: tests/blender/test_doc_examples.py runs that block
  (``sh`` or ``python``) in a scratch folder, at a small resolution (see there).
- ``<!-- properties -->`` on the line before a paragraph: every bare name in backticks in that paragraph
  is an operator or scene property (tests/core/test_docs.py checks it exists).

Flags are checked against the parser of the program the line runs (the file command's from
``command.options.build_parser``, a script's from its ``add_argument`` calls), a flag with no program in
sight against all of them; property names against the ``bpy.props`` annotations in operators/.
This module reads files only: it needs neither Blender nor the bpy module.
"""
from __future__ import annotations

import ast
import re
import shlex
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RUNNABLE = "<!-- runnable -->"
PROPERTIES = "<!-- properties -->"


def doc_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "benchmarks" / "README.md"]


@dataclass(frozen=True)
class Block:
    path: Path
    line: int       # 1-based line of the opening fence
    lang: str
    text: str
    runnable: bool

    def where(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}"


def _split(path: Path):
    """(blocks, prose lines as (number, text), marked property paragraphs as (number, text))."""
    lines = path.read_text(encoding="utf-8").splitlines()
    blocks, prose, marked = [], [], []
    i = 0
    previous = ""
    while i < len(lines):
        line = lines[i]
        fence = re.match(r"^(\s*)(```+)\s*([\w+-]*)", line)
        if fence:
            ticks, start, body = fence.group(2), i, []
            i += 1
            while i < len(lines) and not lines[i].strip().startswith(ticks):
                body.append(lines[i])
                i += 1
            blocks.append(Block(path, start + 1, fence.group(3).lower(), "\n".join(body) + "\n",
                                previous.strip() == RUNNABLE))
            previous = ""
            i += 1
            continue
        if line.strip() == PROPERTIES:
            start, para = i + 1, []
            i += 1
            while i < len(lines) and lines[i].strip() and not lines[i].startswith("```"):
                para.append(lines[i])
                prose.append((i + 1, lines[i]))
                i += 1
            marked.append((start + 1, " ".join(para)))
            previous = ""
            continue
        prose.append((i + 1, line))
        if line.strip():
            previous = line
        i += 1
    return blocks, prose, marked


def blocks(path: Path) -> list[Block]:
    return _split(path)[0]


def prose(path: Path) -> list[tuple[int, str]]:
    return _split(path)[1]


def prose_paragraphs(path: Path) -> list[tuple[int, str]]:
    """Prose outside fences as (first line, text) per paragraph, so a code span broken over two lines
    is read whole."""
    out, start, lines, last = [], None, [], None
    for number, line in prose(path):
        if line.strip() and last is not None and number == last + 1:
            lines.append(line)
        else:
            if lines:
                out.append((start, " ".join(lines)))
            start, lines = number, ([line] if line.strip() else [])
        last = number
    if lines:
        out.append((start, " ".join(lines)))
    return out


def property_paragraphs(path: Path) -> list[tuple[int, str]]:
    return _split(path)[2]


def inline_spans(text: str) -> list[str]:
    return re.findall(r"`([^`]+)`", text)


# --- what exists -------------------------------------------------------------------------------------

# Blender's own command line (docs.blender.org, "Command Line Arguments"): only those the docs may use.
BLENDER_FLAGS = {"--background", "--python", "--python-expr", "--command", "--factory-startup", "--help",
                 "--version", "--addons", "--python-exit-code", "--debug-python", "--online-mode",
                 "--offline-mode"}
PYTEST_FLAGS = {"--lf", "--ff", "--maxfail", "--durations", "--collect-only", "--no-header"}
# What the docs write for "the option of a setting" in general (docs/ARCHITECTURE.md).
PLACEHOLDER_FLAGS = {"--name-with-dashes"}
FILE_SUFFIXES = {"py", "md", "toml", "txt", "json", "png", "csv"}
# Programs whose flags are theirs, not this project's: their lines are not checked.
EXTERNAL = {"pip", "pip3", "apt", "apt-get", "debootstrap", "uv", "pyenv", "brew", "winget", "git",
            "chroot", "curl", "tar", "du", "blender_ext.py", "choco", "xcode-select", "mount", "xdotool"}
# scripts/dev.py's subcommands hand their arguments on to these.
DEV_SUBCOMMANDS = {"demo": "main_job", "build": "build_extension", "test": "pytest"}


def _literal_flags(files) -> set[str]:
    flags = set()
    for path in files:
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            # A flag a script reads by hand: `"--check" in argv`.
            if isinstance(node, ast.Compare) and isinstance(node.left, ast.Constant) \
                    and isinstance(node.left.value, str) and node.left.value.startswith("--"):
                flags.add(node.left.value)
            if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "add_argument":
                names = [a.value for a in node.args if isinstance(a, ast.Constant) and isinstance(a.value, str)]
                optional = any("BooleanOptionalAction" in ast.dump(k.value) for k in node.keywords
                               if k.arg == "action")
                for name in names:
                    if name.startswith("--"):
                        flags.add(name)
                        if optional:
                            flags.add("--no-" + name[2:])
    return flags


def _program_files(stem: str) -> list[Path]:
    """A script's source: scripts/<stem>.py, or the package scripts/<stem>/, or benchmarks/<stem>.py."""
    found = []
    for base in (ROOT / "scripts", ROOT / "benchmarks"):
        if (base / f"{stem}.py").is_file():
            found.append(base / f"{stem}.py")
        if (base / stem).is_dir():
            found += sorted((base / stem).rglob("*.py"))
    return found


@lru_cache(maxsize=None)
def command_flags() -> frozenset[str]:
    """The file command's flags, from its parser (the same for weather_file.py and blender -c)."""
    from command import options

    return frozenset(o for a in options.build_parser()._actions for o in a.option_strings if o.startswith("--"))


@lru_cache(maxsize=None)
def all_flags() -> frozenset[str]:
    ours = _literal_flags(sorted((ROOT / "scripts").rglob("*.py")) + sorted((ROOT / "benchmarks").glob("*.py")))
    dev = set(re.findall(r'"(--[a-z][a-z0-9-]*)"', (ROOT / "scripts" / "dev.py").read_text(encoding="utf-8")))
    return frozenset(ours | dev | command_flags() | BLENDER_FLAGS | PYTEST_FLAGS | PLACEHOLDER_FLAGS)


@lru_cache(maxsize=None)
def program_flags(program: str) -> frozenset[str]:
    if program in ("command", "weather_file"):
        return command_flags() | PLACEHOLDER_FLAGS
    if program == "blender":
        return frozenset(BLENDER_FLAGS)
    if program == "pytest":
        return frozenset(PYTEST_FLAGS | {"--real-blender"})   # dev.py test takes --real-blender too
    files = _program_files(program)
    flags = _literal_flags(files)
    # A script whose parser moved into a module of another name: no narrower check than the union.
    return frozenset(flags) if flags else all_flags()


@lru_cache(maxsize=None)
def properties() -> frozenset[str]:
    """Every property an operator, the scene or object settings, a mineral or the preferences declare:
    the rows of core/schema.py that are Blender properties (not the command's own options), and any class
    annotation in operators/ that is a call (``name: SomethingProperty(...)``)."""
    from core import schema

    names = {s.name for group in ("WEATHER", "SCENE", "MINERAL", "BAKE", "PREFERENCES")
             for s in getattr(schema, group, ())}
    for path in sorted((ROOT / "operators").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef):
                for item in node.body:
                    # Blender's properties are the only annotations that are calls: `x: IntProperty(...)`,
                    # or a helper that returns one (`resolution: _resolution(min=...)`).
                    if isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name) \
                            and isinstance(item.annotation, ast.Call):
                        names.add(item.target.id)
    return frozenset(names)


@lru_cache(maxsize=None)
def operator_ids() -> frozenset[str]:
    ids = set()
    for path in sorted(ROOT.glob("*/*.py")):
        ids |= set(re.findall(r'bl_idname\s*=\s*"([\w.]+)"', path.read_text(encoding="utf-8")))
    return frozenset(ids)


# --- what the docs use -------------------------------------------------------------------------------

def _tokens(text: str) -> list[str]:
    try:
        return shlex.split(text, comments=False)
    except ValueError:
        return text.split()


def flag_uses(command: str) -> list[tuple[str | None, str]]:
    """(program, flag) for every `--flag` in one command line; program None where the line names none
    of ours (check against every parser), "external" for another tool's flags."""
    code, _, comment = command.partition(" #")
    uses = []
    program = None
    pending_script = None
    tokens = _tokens(code)
    for k, token in enumerate(tokens):
        base = token.rsplit("/", 1)[-1]
        if base in EXTERNAL:
            program = "external"
        if program == "external":
            continue
        if base == "pytest":
            program = "pytest"
        elif base == "blender":
            program = "blender"
        elif program == "blender" and base == "stone_weathering" and tokens[k - 1] in ("-c", "--command"):
            program = "command"
        elif program == "blender" and tokens[k - 1:k] == ["--python"]:
            pending_script = Path(base).stem
        elif token == "--" and pending_script:
            program, pending_script = pending_script, None
        elif base.endswith(".py") and not token.startswith("-"):
            program = Path(base).stem
        elif program == "dev" and base in DEV_SUBCOMMANDS:
            program = DEV_SUBCOMMANDS[base]
        for flag in re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", token):
            uses.append((program, flag))
    if program != "external":
        uses += [(program, f) for f in re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", comment)]
    return uses


def shell_lines(text: str) -> list[str]:
    """A shell block's commands: continuation lines joined, and a quoted argument over several lines
    (`--python-expr "..."`) kept whole."""
    out, current = [], ""
    for line in text.splitlines():
        if line.endswith("\\"):
            current += line[:-1] + " "
            continue
        current += line
        try:
            shlex.split(current, comments=True)
        except ValueError:   # an open quote: the argument goes on on the next line
            current += "\n"
            continue
        out.append(current)
        current = ""
    if current:
        out.append(current)
    return [line for line in out if line.strip()]


def _call_keywords(text: str, name: str) -> list[str]:
    """Keyword names at the top level of every call `name(...)` in `text`."""
    found = []
    for match in re.finditer(rf"\b{re.escape(name)}\(", text):
        depth, i, start = 1, match.end(), match.end()
        while i < len(text) and depth:
            depth += {"(": 1, "[": 1, "{": 1, ")": -1, "]": -1, "}": -1}.get(text[i], 0)
            i += 1
        inside, level, top = text[start:i - 1], 0, []
        for ch in inside:
            level += {"(": 1, "[": 1, "{": 1, ")": -1, "]": -1, "}": -1}.get(ch, 0)
            top.append(ch if level == 0 else " ")
        found += re.findall(r"(?<![\w.'\"])([a-z_][a-z0-9_]*)\s*=(?!=)", "".join(top))
    return found


def property_uses(text: str) -> list[str]:
    """Property names a piece of docs text uses: keywords of the operators' calls, attributes of the
    settings (`scene.stone_weathering.x`, `settings.x`)."""
    names = []
    for call in ("weather_stone", "weather_stone_bake"):
        names += _call_keywords(text, call)
    # (not a file name: core/settings.py, docs/settings.md)
    names += [n for n in re.findall(r"(?<![\w\"'/])(?:stone_weathering|settings)\.([a-z_][a-z0-9_]*)(?![\w(])", text)
              if n not in FILE_SUFFIXES]
    return names


def bare_names(paragraph: str) -> list[str]:
    """The bare lower-case names in backticks in a marked properties paragraph."""
    return [s for s in inline_spans(paragraph) if re.fullmatch(r"[a-z_][a-z0-9_]*", s)]

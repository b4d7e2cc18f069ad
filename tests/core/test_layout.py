"""The house rules of the layout (docs/ARCHITECTURE.md), read from the source with ast, without Blender.

- core/ never imports Blender (bpy, bmesh, mathutils), at module level or inside a function;
- dependencies point one way: core imports nothing of operators/, ui/ or command/; operators/ nothing of
  ui/; command/ nothing of operators/ or ui/ (it runs without Blender too);
- no import cycle among the project's modules, counting imports inside functions;
- no ``_private`` name of one module used from another (imported, or read as ``module._name``);
- every package and module has a docstring saying its job.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("core", "operators", "ui", "command")
BLENDER = {"bpy", "bmesh", "mathutils", "gpu", "blf"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            found[_module_name(path)] = path
    return found


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _resolve(importer: str, node: ast.ImportFrom) -> str:
    """The absolute dotted name `from <...> import` refers to, inside the project."""
    if node.level == 0:
        return node.module or ""
    base = importer.split(".")
    if not _is_package(importer):
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    if not base:  # above the project's packages: the extension's own __init__
        return node.module or ""
    return ".".join(base + ([node.module] if node.module else []))


def _imports(name: str):
    """(imported project module, names taken from it, line) for every import in module `name`, and the
    module's plain-`import` targets outside the project, for the Blender check."""
    tree = ast.parse(MODULES[name].read_text(encoding="utf-8"))
    project, outside, aliases = [], [], {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                outside.append((alias.name.split(".")[0], node.lineno))
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(name, node)
            if node.level == 0:
                outside.append((target.split(".")[0], node.lineno))
            for alias in node.names:
                sub = f"{target}.{alias.name}" if target else alias.name
                if sub in MODULES:  # from . import module
                    project.append((sub, (), node.lineno))
                    aliases[alias.asname or alias.name] = sub
                elif target in MODULES:
                    project.append((target, (alias.name,), node.lineno))
    return tree, project, outside, aliases


GRAPH = {name: _imports(name) for name in MODULES}


def test_the_layout_has_the_packages_it_promises():
    for package in PACKAGES:
        assert (ROOT / package / "__init__.py").is_file(), package


@pytest.mark.parametrize("name", sorted(MODULES))
def test_every_module_says_its_job(name):
    tree = GRAPH[name][0]
    doc = ast.get_docstring(tree)
    assert doc and doc.strip(), f"{MODULES[name].relative_to(ROOT)} has no docstring"


def test_core_never_imports_blender():
    offenders = [f"{MODULES[n].relative_to(ROOT)}:{line} imports {mod}"
                 for n in MODULES if n.split(".")[0] == "core"
                 for mod, line in GRAPH[n][2] if mod in BLENDER]
    assert not offenders, offenders


ALLOWED = {"core": {"core"}, "command": {"core", "command"}, "operators": {"core", "command", "operators"},
           "ui": {"core", "command", "operators", "ui"}}


def test_dependencies_point_one_way():
    offenders = [f"{MODULES[n].relative_to(ROOT)}:{line} imports {target}"
                 for n in MODULES for target, _names, line in GRAPH[n][1]
                 if target.split(".")[0] not in ALLOWED[n.split(".")[0]]]
    assert not offenders, offenders


def _edges(name):
    """The project modules `name` imports, each package import counted as its __init__ (not a cycle
    through a package's own re-exports of its children)."""
    return {t for t, _names, _line in GRAPH[name][1] if t != name and not name.startswith(t + ".")}


def test_there_is_no_import_cycle():
    state, stack, cycles = {}, [], []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(_edges(node)):
            if state.get(nxt) == "open":
                cycles.append(" → ".join(stack[stack.index(nxt):] + [nxt]))
            elif nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = "done"

    for name in sorted(MODULES):
        if name not in state:
            visit(name)
    assert not cycles, cycles


def _private(attr: str) -> bool:
    return attr.startswith("_") and not (attr.startswith("__") and attr.endswith("__"))


def test_no_private_name_is_used_from_another_module():
    offenders = []
    for name in MODULES:
        tree, project, _outside, aliases = GRAPH[name]
        where = MODULES[name].relative_to(ROOT)
        for target, names, line in project:
            for n in names:
                if _private(n) and target != name:
                    offenders.append(f"{where}:{line} imports {target}.{n}")
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in aliases and _private(node.attr)):
                offenders.append(f"{where}:{node.lineno} uses {aliases[node.value.id]}.{node.attr}")
    assert not offenders, offenders


def _architecture_rows():
    """{module: allowed imports} from docs/ARCHITECTURE.md's tables headed `| module | job | may import |`.

    An entry of "may import" is a module or package, written from the module's own top package (`volume`
    in a core row means core.volume) or absolutely (`core.schema` in a command row); a package allows
    each of its modules."""
    rows, in_table = {}, False
    for line in (ROOT / "docs" / "ARCHITECTURE.md").read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")] if line.startswith("|") else []
        if cells[:3] == ["module", "job", "may import"]:
            in_table = True
            continue
        if not cells:
            in_table = False
        if not in_table or set(cells[0]) <= set("-: "):
            continue
        name = cells[0].strip("`")
        top = name.split(".")[0]
        allowed = set()
        for entry in (e.strip().strip("`") for e in cells[2].split(",")):
            if entry and entry != "—":
                allowed.add(entry if entry.split(".")[0] in PACKAGES else f"{top}.{entry}")
        assert name not in rows, f"{name} is listed twice in docs/ARCHITECTURE.md"
        rows[name] = allowed
    return rows


def test_architecture_lists_every_module_and_what_it_may_import():
    rows = _architecture_rows()
    assert sorted(set(MODULES) - set(rows)) == [], "modules missing from docs/ARCHITECTURE.md"
    assert sorted(set(rows) - set(MODULES)) == [], "docs/ARCHITECTURE.md lists modules that do not exist"
    offenders = []
    for name, allowed in rows.items():
        for target in sorted(_edges(name)):
            if not any(target == a or target.startswith(a + ".") for a in allowed):
                offenders.append(f"{name} imports {target}, which docs/ARCHITECTURE.md does not allow it")
    assert not offenders, offenders

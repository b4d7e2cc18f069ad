"""The docs cannot drift from the code: every `--flag` README.md, docs/ and benchmarks/README.md name
exists in the parser of the program they give it to, and every operator or scene property they name
exists in operators/. No Blender needed: the flags come from the file command's parser and the scripts'
``add_argument`` calls, the properties from the ``bpy.props`` annotations, both read with ast
(tests/doc_blocks.py). The runnable examples themselves run in tests/blender/test_doc_examples.py.

Renaming a documented flag (``--drop-fragments`` in command/options.py) or property (``drop_fragments``
in operators/properties.py) without the docs makes these tests fail, naming the file and line.
"""
from __future__ import annotations

import re

import pytest

from tests import doc_blocks as docs

DOCS = docs.doc_files()


def _ids(paths):
    return [str(p.relative_to(docs.ROOT)) for p in paths]


def _flag_problems(path):
    problems = []

    def check(where, text):
        for program, flag in docs.flag_uses(text):
            if program == "external":
                continue
            known = docs.program_flags(program) if program else docs.all_flags()
            if flag not in known:
                problems.append(f"{where}: {flag} is not an option of {program or 'any program here'}")

    for block in docs.blocks(path):
        if block.lang in ("sh", "bash", "shell", "console", "", "text", "powershell", "bat"):
            for k, line in enumerate(docs.shell_lines(block.text)):
                check(f"{block.where()}+{k + 1}", line)
    for number, line in docs.prose_paragraphs(path):
        where = f"{path.relative_to(docs.ROOT)}:{number}"
        for span in docs.inline_spans(line):
            check(where, span)
        outside = "".join(line.split("`")[0::2])
        for flag in docs.flag_uses(outside):
            if flag[1] not in docs.all_flags():
                problems.append(f"{where}: {flag[1]} is not an option of any program here")
    return problems


@pytest.mark.parametrize("path", DOCS, ids=_ids(DOCS))
def test_every_documented_flag_exists(path):
    assert _flag_problems(path) == []


def _property_problems(path):
    known = docs.properties() | {i.split(".", 1)[1] for i in docs.operator_ids() if "." in i}
    problems = []
    texts = [(b.where(), b.text) for b in docs.blocks(path) if b.lang in ("python", "py", "sh", "bash", "")]
    texts += [(f"{path.relative_to(docs.ROOT)}:{n}", span) for n, line in docs.prose_paragraphs(path)
              for span in docs.inline_spans(line)]
    for where, text in texts:
        problems += [f"{where}: {name} is no operator or scene property" for name in docs.property_uses(text)
                     if name not in known]
    for number, paragraph in docs.property_paragraphs(path):
        problems += [f"{path.relative_to(docs.ROOT)}:{number}: `{name}` (a marked properties paragraph) is "
                     "no operator or scene property" for name in docs.bare_names(paragraph)
                     if name not in docs.properties()]
    return problems


@pytest.mark.parametrize("path", DOCS, ids=_ids(DOCS))
def test_every_documented_property_exists(path):
    assert _property_problems(path) == []


def test_the_readers_find_what_they_check():
    """The checks above pass on nothing if the readers break: they must see the file command's flags,
    the operator's properties, and examples in the docs."""
    assert {"--resolution", "--drop-fragments", "--preset", "--no-blender"} <= docs.command_flags()
    assert {"resolution", "drop_fragments", "mask", "exposure_strength", "lower", "size"} <= docs.properties()
    assert docs.flag_uses("blender --background --python scripts/weather_file.py -- a.obj b.obj --radius 2") == \
        [("blender", "--background"), ("blender", "--python"), ("weather_file", "--radius")]
    assert docs.flag_uses("python3.11 scripts/dev.py demo --quick") == [("main_job", "--quick")]
    assert docs.flag_uses("sudo apt-get install --no-install-recommends x") == []
    assert docs.property_uses("bpy.ops.object.weather_stone(resolution=96, minerals=[{'name': 'a'}])") == \
        ["resolution", "minerals"]
    runnable = [b for p in DOCS for b in docs.blocks(p) if b.runnable]
    assert len(runnable) >= 4, "the runnable examples are marked in README.md and docs/"
    assert any(docs.property_paragraphs(p) for p in DOCS)


def test_a_renamed_flag_is_caught():
    """What a rename does to the check: a doc line that uses a flag the parser no longer has."""
    renamed = docs.command_flags() - {"--drop-fragments"}
    uses = docs.flag_uses("python scripts/weather_file.py a.stl b.ply --drop-fragments 0")
    assert [f for p, f in uses if f not in renamed] == ["--drop-fragments"]


def test_pictures_exist_and_stay_small():
    """Every picture the docs show is in the repository, a PNG under 300 KB (scripts/make_doc_images.py
    writes them so), and every picture in docs/img is shown somewhere."""
    shown = set()
    for path in DOCS:
        for target in re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", path.read_text(encoding="utf-8")):
            picture = (path.parent / target).resolve()
            assert picture.is_file(), f"{path.relative_to(docs.ROOT)}: {target} does not exist"
            assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f"{target} is not a PNG"
            assert picture.stat().st_size < 300 * 1024, f"{target} is {picture.stat().st_size // 1024} KB"
            shown.add(picture)
    assert shown, "the README shows pictures"
    assert set((docs.ROOT / "docs" / "img").glob("*.png")) <= shown, "a picture in docs/img is shown nowhere"


EXAMPLES = {  # docs/examples.md: a runnable script for each, setting at least these
    "mask": {"mask", "invert_mask"},
    "exposure": {"exposure_strength", "exposure_direction"},
    "tafoni": {"mode", "steps", "bubble_radius"},
    "aging sequence": {"iterations", "sequence"},
    "bake": {"size", "samples", "directory"},
    "hollows": {"hollows", "materials"},
}


def test_each_directable_setting_has_a_runnable_example_whose_names_are_checked():
    """docs/examples.md's scripts name their settings where the property check reads them (keywords of the
    operators' calls, a result's ``stone_weathering.x``), so a renamed property fails
    test_every_documented_property_exists on examples.md; tests/blender/test_doc_examples.py runs them."""
    path = docs.ROOT / "docs" / "examples.md"
    scripts = [b for b in docs.blocks(path) if b.runnable and b.lang == "python"]
    used = [set(docs.property_uses(b.text)) for b in scripts]
    for topic, names in EXAMPLES.items():
        assert any(names <= u for u in used), f"docs/examples.md has no runnable script setting {sorted(names)} ({topic})"
    renamed = docs.properties() - {"exposure_strength"}
    assert sorted({n for u in used for n in u} - renamed) == ["exposure_strength"]
    for doc in ("README.md", "docs/headless.md"):
        assert "examples.md" in (docs.ROOT / doc).read_text(encoding="utf-8"), f"{doc} links the examples"

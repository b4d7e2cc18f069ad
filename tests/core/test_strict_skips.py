"""tests/conftest.py's rule, on a throw-away suite run by a child pytest with the hook as a plugin: under
strict mode a skip fails, whether a test skips itself or its module skips while it is collected (a
module-level ``pytest.importorskip``, as test_batch.py and test_file_command.py have), and ``CI`` counts
however it is spelled; otherwise a skip stays a skip."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

SUITE = {
    "test_module_skip.py": "import pytest\n"
                           "pytest.importorskip('no_such_module_for_the_strict_test')\n"
                           "def test_never_collected():\n    pass\n",
    "test_skips.py": "import pytest\n"
                     "def test_skips_itself():\n    pytest.skip('not here')\n"
                     "@pytest.fixture\ndef unavailable():\n    pytest.skip('no fixture here')\n"
                     "def test_skipped_by_its_fixture(unavailable):\n    pass\n"
                     "@pytest.mark.xfail(reason='a known failure', strict=True)\n"
                     "def test_known_failure():\n    assert False\n"
                     "def test_passes():\n    pass\n",
}


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    folder = tmp_path_factory.mktemp("strict_suite")
    for name, text in SUITE.items():
        (folder / name).write_text(text)
    return folder


def outcomes(suite, **env):
    """{test or module: outcome} of the throw-away suite under exactly these variables of the two."""
    child = {k: v for k, v in os.environ.items() if k not in ("CI", "STONE_WEATHERING_STRICT")}
    child.update(env, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-m", "pytest", "-p", "tests.conftest", "-p", "no:cacheprovider",
                           "--continue-on-collection-errors", "-rA", "-q", str(suite)],
                          capture_output=True, text=True, cwd=str(suite), env=child, timeout=120)
    seen = {}
    for line in proc.stdout.splitlines():
        word, _, rest = line.partition(" ")
        if word in ("PASSED", "FAILED", "ERROR", "SKIPPED", "XFAIL", "XPASS"):
            # "SKIPPED [1] test_module_skip.py:2: reason" names the file; the others the test id
            name = rest.split(" - ")[0].split()[-1] if word != "SKIPPED" else rest.split()[1].split(":")[0]
            seen[name.split("::")[-1]] = word
    return proc.returncode, seen, proc.stdout


LENIENT = {"test_module_skip.py": "SKIPPED", "test_skips.py": "SKIPPED", "test_known_failure": "XFAIL",
           "test_passes": "PASSED"}
STRICTLY = {"test_module_skip.py": "ERROR", "test_skips_itself": "FAILED", "test_skipped_by_its_fixture": "ERROR",
            "test_known_failure": "XFAIL", "test_passes": "PASSED"}


@pytest.mark.parametrize("env", [{}, {"CI": "0"}, {"CI": "false"}], ids=["unset", "CI=0", "CI=false"])
def test_a_skip_stays_a_skip_outside_strict_mode(suite, env):
    code, seen, out = outcomes(suite, **env)
    assert code == 0 and seen == LENIENT, out


@pytest.mark.parametrize("env", [{"CI": "true"}, {"CI": "1"}, {"CI": "yes"}, {"STONE_WEATHERING_STRICT": "1"}],
                         ids=["CI=true", "CI=1", "CI=yes", "STRICT=1"])
def test_under_strict_mode_every_skip_fails(suite, env):
    code, seen, out = outcomes(suite, **env)
    assert code != 0 and seen == STRICTLY, out
    assert "(the whole module, while it was collected): Skipped: could not import " \
           "'no_such_module_for_the_strict_test'" in out, out

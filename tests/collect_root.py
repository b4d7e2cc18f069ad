"""A pytest plugin (pytest.ini's `-p tests.collect_root`): the checkout's root is Blender's extension
package, never a test package, so pytest collects it as a plain folder. Otherwise pytest imports the
root's __init__.py as a package named after the folder, which fails for a clone whose folder name is no
Python name (`stone-weathering`) and would need bpy for the core tests."""
import pytest
from _pytest.main import Dir


@pytest.hookimpl(tryfirst=True)
def pytest_collect_directory(path, parent):
    if path == parent.config.rootpath:
        return Dir.from_parent(parent, path=path)

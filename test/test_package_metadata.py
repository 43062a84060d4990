"""
The package's metadata: every module the code imports is declared, and it says what it is.

rosdep installs what package.xml declares, nothing else: a module imported but not declared
works on the developer's machine and fails on a fresh one. Every third-party import of the
package (every ``import`` statement of every module, at any depth, parsed with ``ast``) must
map to an ``exec_depend``; every one of the tests to an ``exec_depend`` or ``test_depend``.
A module rosdep has no key for is pinned in ``scripts/requirements.txt`` (pip) and named in a
comment of package.xml instead.
"""

import ast
from pathlib import Path
import sys
import xml.etree.ElementTree as ElementTree

REPO_ROOT = Path(__file__).resolve().parent.parent
# Python modules whose rosdep key is not their own name.
ROSDEP_KEY = {'numpy': 'python3-numpy', 'yaml': 'python3-yaml', 'pytest': 'python3-pytest',
              'hypothesis': 'python3-hypothesis', 'pinocchio': 'pinocchio',
              'scipy': 'python3-scipy', 'matplotlib': 'python3-matplotlib'}
# Python modules rosdep has no key for (installed with pip).
PIP_ONLY = {'rosbags', 'threadpoolctl'}
# Part of this repository: the package, the benchmarks, and the tests' own modules.
LOCAL = {'collision_detector', 'bench'} | {path.stem for path in (REPO_ROOT / 'test').glob('*.py')}


def imported_modules(paths):
    """Return the top-level names of every absolute import in the files ``paths``."""
    names = set()
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(alias.name.split('.')[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names.add(node.module.split('.')[0])
    return names


def third_party(names):
    return {name for name in names
            if name not in sys.stdlib_module_names and name not in LOCAL}


def declared(*tags):
    root = ElementTree.parse(REPO_ROOT / 'package.xml').getroot()
    keys = {element.text.strip() for tag in tags for element in root.iter(tag)}
    text = (REPO_ROOT / 'package.xml').read_text(encoding='utf-8')
    pinned = (REPO_ROOT / 'scripts' / 'requirements.txt').read_text(encoding='utf-8')
    return keys | {name for name in PIP_ONLY
                   if '<!--' in text and f'pip install {name}' in text
                   and f'\n{name}==' in pinned}


def test_every_import_of_the_package_is_an_exec_depend():
    modules = third_party(imported_modules((REPO_ROOT / 'collision_detector').rglob('*.py')))
    assert {'rclpy', 'numpy', 'pinocchio'} <= modules  # the parse sees the imports
    missing = {ROSDEP_KEY.get(name, name) for name in modules} - declared('exec_depend')
    assert not missing, f'imported but not declared in package.xml: {sorted(missing)}'


def test_every_import_of_the_tests_is_declared():
    modules = third_party(imported_modules((REPO_ROOT / 'test').glob('*.py')))
    missing = {ROSDEP_KEY.get(name, name) for name in modules} \
        - declared('exec_depend', 'test_depend')
    assert not missing, f'imported by the tests but not declared: {sorted(missing)}'


def test_the_metadata_describes_a_sensor_under_the_base():
    description = ' '.join(ElementTree.parse(REPO_ROOT / 'package.xml').getroot()
                           .find('description').text.split())
    setup = (REPO_ROOT / 'setup.py').read_text()
    for text in (description, setup):
        assert 'base' in text
        assert 'wrist' not in text.lower()

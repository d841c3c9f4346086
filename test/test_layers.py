"""The layer rule of docs/design.md, checked on the import statements of every module: imports
point down only, and the numerical cores (and the bag writer and reader) never import rclpy."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ('anc_msgs_py', 'anc_plants', 'anc_control', 'anc_suite', 'anc_bench')
ROS = ('rclpy', 'rcl_interfaces', 'rosidl_runtime_py')

#: (module prefix, layer); the longest matching prefix wins
LAYERS = (
    ('anc_msgs_py', 0),
    ('anc_plants', 1), ('anc_control', 1),
    ('anc_suite.bag.writer', 1), ('anc_suite.bag.reader', 1),
    ('anc_suite.ros', 2), ('anc_suite.registry', 2),
    ('anc_suite.nodes', 3),
    ('anc_suite', 4), ('anc_bench', 4),
)


def layer(module: str) -> int:
    best = max((p for p, _ in LAYERS if module == p or module.startswith(p + '.')), key=len)
    return dict(LAYERS)[best]


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def imports(path: Path):
    """(imported module, line, at module level) of every import statement in ``path``."""
    tree = ast.parse(path.read_text(encoding='utf-8'))
    top = set(map(id, tree.body))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node.lineno, id(node) in top
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for a in node.names:    # a submodule, or a name: what its package's __init__ gives
                yield f'{node.module}.{a.name}', node.lineno, id(node) in top


MODULES = sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob('*.py'))


def test_every_package_is_checked():
    assert len(MODULES) > 60


@pytest.mark.parametrize('path', MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_point_down(path):
    me = module_name(path)
    mine = layer(me)
    wrong = []
    for mod, line, _ in imports(path):
        if mod.split('.')[0] in PACKAGES and layer(mod) > mine:
            wrong.append(f'line {line}: {mod} (layer {layer(mod)} > {mine})')
        if mine == 1 and mod.split('.')[0] in ROS:
            wrong.append(f'line {line}: {mod} (a core imports ROS)')
    assert not wrong, f'{me} imports upwards: ' + '; '.join(wrong)


@pytest.mark.parametrize('pkg', ['anc_suite.bag', 'anc_suite.study'])
def test_tools_without_rclpy_at_module_level(pkg):
    """Reading bags and writing the report need no ROS installation."""
    for path in sorted((ROOT / pkg.replace('.', '/')).rglob('*.py')):
        for mod, line, top in imports(path):
            assert not (top and mod.split('.')[0] in ROS), f'{path.name}:{line} imports {mod}'


def test_the_rule_catches_an_upward_import(tmp_path):
    """A core module that imported a node would fail the check above."""
    assert layer('anc_suite.nodes.plant') > layer('anc_control.pdc')
    assert layer('anc_suite.study.runs') > layer('anc_suite.ros.graph') > layer('anc_suite.bag.writer')
    src = tmp_path / 'm.py'
    src.write_text('import os\ndef f():\n    from anc_suite.nodes.plant import PlantSimulator\n')
    assert [(m, top) for m, _, top in imports(src)] == [
        ('os', True), ('anc_suite.nodes.plant.PlantSimulator', False)]


#: a function may run past MAX_LINES when a comment right under its ``def`` line says why
LONG_REASON = '# longer than 80 lines:'
MAX_LINES = 80


def long_functions(path: Path) -> list[str]:
    lines = path.read_text(encoding='utf-8').splitlines()
    out = []
    for node in ast.walk(ast.parse('\n'.join(lines))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = node.end_lineno - node.lineno + 1
            first = node.body[0].lineno - 1        # the line under the signature
            head = '\n'.join(lines[node.lineno - 1:first + 1])
            if n > MAX_LINES and LONG_REASON not in head:
                out.append(f'{node.name} (line {node.lineno}, {n} lines)')
    return out


def test_no_function_longer_than_80_lines():
    found = {str(p.relative_to(ROOT)): f for p in MODULES if (f := long_functions(p))}
    assert not found, found


def test_the_length_check_counts_and_accepts_a_reason(tmp_path):
    body = ''.join(f'    x{i} = {i}\n' for i in range(MAX_LINES))
    plain = tmp_path / 'plain.py'
    plain.write_text('def f():\n' + body)
    assert long_functions(plain) == [f'f (line 1, {MAX_LINES + 1} lines)']
    told = tmp_path / 'told.py'
    told.write_text(f'def f():\n    {LONG_REASON} one table, read top to bottom\n' + body)
    assert long_functions(told) == []

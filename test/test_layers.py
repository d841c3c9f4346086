"""The layer rule of docs/design.md, checked on the import statements of every module.

Each module sits on a floor (ground < plant and control cores < composition < ROS runtime <
nodes < tools); imports point down only, or along a floor within the same group (the plant cores
and the control cores share a floor and never import each other); the ground floor and the cores
(and the bag writer and reader) never import rclpy; and no set of modules imports itself round a
circle (at module level or inside a function: either way it is a tangle to carry on)."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ('anc_core', 'anc_msgs_py', 'anc_plants', 'anc_control', 'anc_compose', 'anc_suite',
            'anc_bench')
ROS = ('rclpy', 'rcl_interfaces', 'rosidl_runtime_py')

GROUND, CORES, COMPOSITION, RUNTIME, NODES, TOOLS = range(6)

#: (module prefix, floor, group); the longest matching prefix wins
LAYERS = (
    ('anc_core', GROUND, 'ground'), ('anc_msgs_py', GROUND, 'messages'),
    ('anc_plants', CORES, 'plants'), ('anc_control', CORES, 'control'),
    ('anc_suite.bag.writer', CORES, 'bag'), ('anc_suite.bag.reader', CORES, 'bag'),
    ('anc_compose', COMPOSITION, ''), ('anc_suite.registry', COMPOSITION, ''),
    ('anc_suite.ros', RUNTIME, ''),
    ('anc_suite.nodes', NODES, ''),
    ('anc_suite', TOOLS, ''), ('anc_bench', TOOLS, ''),
)
#: modules whose floor is not their prefix's (none now: ``anc_control`` is cores throughout)
EXACT: dict = {}
#: the floors whose modules must not import ROS (anc_msgs_py builds its QoS inside functions)
NO_ROS = (GROUND, CORES)


def place(module: str, layers=LAYERS, exact=None) -> tuple[int, str]:
    """(floor, group) of ``module``."""
    exact = EXACT if exact is None else exact
    if module in exact:
        return exact[module]
    best = max((e for e in layers if module == e[0] or module.startswith(e[0] + '.')),
               key=lambda e: len(e[0]))
    return best[1], best[2]


def layer(module: str) -> int:
    return place(module)[0]


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def imports(path: Path, package: str = ''):
    """(imported module, line, at module level) of every import statement in ``path``; a
    relative import is resolved in ``package`` (the module's own package; left out without)."""
    tree = ast.parse(path.read_text(encoding='utf-8'))
    top = set(map(id, tree.body))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node.lineno, id(node) in top
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ''
            if node.level:
                if not package:
                    continue
                up = package.split('.')[:len(package.split('.')) - node.level + 1]
                base = '.'.join(up + ([base] if base else []))
            for a in node.names:    # a submodule, or a name: what its package's __init__ gives
                yield f'{base}.{a.name}', node.lineno, id(node) in top


def resolve(name: str, known) -> str | None:
    """The module of ``known`` that the imported ``name`` loads (its longest known prefix)."""
    while name and name not in known:
        name = name.rpartition('.')[0]
    return name or None


def check_tree(root: Path, packages=PACKAGES, layers=LAYERS, exact=None) -> list[str]:
    """Every breach of the layer rule under ``root``: upward or sideways imports, ROS in the
    ground or a core, and import circles (one line each)."""
    paths = sorted(p for pkg in packages for p in (root / pkg).rglob('*.py'))
    names = {module_name(p, root): p for p in paths}
    wrong, graph = [], {m: set() for m in names}
    for me, path in names.items():
        floor, group = place(me, layers, exact)
        package = me if path.name == '__init__.py' else me.rpartition('.')[0]
        for mod, line, _ in imports(path, package):
            if mod.split('.')[0] not in packages:
                if floor in NO_ROS and mod.split('.')[0] in ROS and not me.startswith('anc_msgs_py'):
                    wrong.append(f'{me} line {line}: {mod} (the ground or a core imports ROS)')
                continue
            target = resolve(mod, names)
            if target is None or target == me:
                continue
            graph[me].add(target)
            # importing a.b.c runs the __init__ of a and a.b first: those are imported too
            # (except the importer's own packages, which are loading already)
            parts = target.split('.')
            for i in range(1, len(parts)):
                pkg = '.'.join(parts[:i])
                if pkg in names and not (me == pkg or me.startswith(pkg + '.')):
                    graph[me].add(pkg)
            their, their_group = place(target, layers, exact)
            if their > floor:
                wrong.append(f'{me} line {line}: {mod} (floor {their} > {floor})')
            elif their == floor and their_group != group:
                wrong.append(f'{me} line {line}: {mod} (sideways: {their_group} from {group})')
    wrong += [f'import circle among: {", ".join(c)}' for c in circles(graph)]
    return wrong


def circles(graph: dict) -> list[list[str]]:
    """The strongly connected sets of more than one module (Tarjan), each sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


MODULES = sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob('*.py'))


def test_every_package_is_checked():
    assert len(MODULES) > 60


def test_the_tree_keeps_the_layers():
    found = check_tree(ROOT)
    assert not found, '\n'.join(found)


def test_the_plants_import_no_controller():
    """``import anc_plants`` loads nothing of anc_control (in a fresh interpreter)."""
    import subprocess
    import sys

    code = ('import sys, anc_plants; '
            'sys.exit(sorted(m for m in sys.modules if m.startswith("anc_control")) or 0)')
    run = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 0, run.stderr


@pytest.mark.parametrize('pkg', ['anc_suite.bag', 'anc_suite.study'])
def test_tools_without_rclpy_at_module_level(pkg):
    """Reading bags and writing the report need no ROS installation."""
    for path in sorted((ROOT / pkg.replace('.', '/')).rglob('*.py')):
        for mod, line, top in imports(path):
            assert not (top and mod.split('.')[0] in ROS), f'{path.name}:{line} imports {mod}'


def _tree(root: Path, files: dict) -> Path:
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return root


#: the floors of the synthetic trees below
_TOY = (('low', GROUND, 'ground'), ('mid_a', CORES, 'a'), ('mid_b', CORES, 'b'),
        ('top', TOOLS, ''))


def _check(root: Path) -> list[str]:
    return check_tree(root, packages=('low', 'mid_a', 'mid_b', 'top'), layers=_TOY, exact={})


def test_the_check_passes_a_clean_tree(tmp_path):
    _tree(tmp_path, {'low/__init__.py': '', 'mid_a/__init__.py': 'import low\n',
                     'mid_b/__init__.py': 'from low import x\n',
                     'top/__init__.py': 'import mid_a\nimport mid_b\n'})
    assert _check(tmp_path) == []


def test_the_check_catches_an_upward_a_sideways_and_a_ros_import(tmp_path):
    _tree(tmp_path, {'low/__init__.py': 'def f():\n    from top import run\n',
                     'mid_a/__init__.py': 'from mid_b.core import g\nimport rclpy\n',
                     'mid_b/__init__.py': '', 'mid_b/core.py': '', 'top/__init__.py': ''})
    found = _check(tmp_path)
    assert any(f.startswith('low line 2: top.run (floor 5 > 0)') for f in found), found
    assert any('mid_a line 1: mid_b.core.g (sideways: b from a)' in f for f in found), found
    assert any('mid_a line 2: rclpy' in f for f in found), found


def test_the_check_catches_a_circle(tmp_path):
    """Two modules of one floor importing each other (one inside a function) are a circle, as
    anc_plants.base → anc_control.schema → anc_control → simulate → anc_plants was."""
    _tree(tmp_path, {'low/__init__.py': '', 'mid_a/__init__.py': '',
                     'mid_a/one.py': 'from mid_a.two import f\n',
                     'mid_a/two.py': 'def f():\n    from mid_a import one\n',
                     'mid_b/__init__.py': '', 'top/__init__.py': ''})
    assert _check(tmp_path) == ['import circle among: mid_a.one, mid_a.two']


def test_the_check_catches_a_circle_through_a_package_init(tmp_path):
    """The circle anc_plants.base → anc_control.schema had: the schema module itself imports
    nothing, but loading it runs its package's ``__init__``, which imported the plants back."""
    _tree(tmp_path, {'low/__init__.py': '', 'mid_b/__init__.py': '',
                     'mid_a/__init__.py': 'from .base import Plant\n',
                     'mid_a/base.py': 'from top.schema import Param\n',
                     'top/__init__.py': 'from top.sim import run\n',
                     'top/schema.py': '', 'top/sim.py': 'from mid_a import Plant\n'})
    found = _check(tmp_path)
    assert 'import circle among: mid_a, mid_a.base, top, top.sim' in found, found


def test_the_floors_are_ordered():
    assert layer('anc_core.schema') < layer('anc_plants.base') == layer('anc_control.pdc')
    assert layer('anc_control.pdc') < layer('anc_compose.simulate') < layer('anc_suite.ros.graph')
    assert layer('anc_suite.ros.graph') < layer('anc_suite.nodes.plant') < layer('anc_suite.study.runs')
    assert place('anc_plants.base')[1] != place('anc_control.pdc')[1]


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


#: the modules that are the registries: the controllers, the nodes, the plants
REGISTRIES = ('anc_compose/registry.py', 'anc_suite/registry.py', 'anc_plants/__init__.py')


def _names() -> set:
    from anc_compose.registry import CONTROLLERS
    from anc_plants import PLANTS

    return set(CONTROLLERS) | set(PLANTS)


def name_lists(path: Path, names: set) -> list[str]:
    """The tuples, lists, sets and dict keys in ``path`` that hold two or more controller or
    plant names (a topic or node path counts by its first part: ``'str/u'``, ``'/pdc'``)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
        elts = (node.elts if isinstance(node, (ast.Tuple, ast.List, ast.Set))
                else node.keys if isinstance(node, ast.Dict) else [])
        hits = [e.value for e in elts if isinstance(e, ast.Constant) and isinstance(e.value, str)
                and e.value.strip('/').split('/')[0] in names]
        if len(hits) >= 2:
            out.append(f'line {node.lineno}: {hits}')
    return out


def test_no_list_of_controller_or_plant_names_outside_the_registries():
    """A controller or plant added to the registry reaches every table: none keeps its own list
    (the study's, the bench's and the scenario study's tables are config/*.yaml)."""
    names = _names()
    found = {rel: f for p in MODULES if (rel := str(p.relative_to(ROOT))) not in REGISTRIES
             and (f := name_lists(p, names))}
    assert not found, found


def test_the_name_check_finds_a_list(tmp_path):
    bad = tmp_path / 'bad.py'
    bad.write_text("TOPICS = ('str/u', 'pdc/u')\nCOST = {'isolator': 1, 'duct': 2}\nONE = ('str',)\n")
    assert name_lists(bad, _names()) == ["line 1: ['str/u', 'pdc/u']",
                                         "line 2: ['isolator', 'duct']"]

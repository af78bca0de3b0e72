"""The package's import graph has no circle, counting every import: module-level and inside
functions (a function-level import only hides a circle from the interpreter, not from a reader)."""
import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / 'star_ros'


def module_names(root: Path) -> dict[Path, str]:
    """``{file: dotted module name}`` of every module under ``root`` (a package directory)."""
    names = {}
    for f in sorted(root.rglob('*.py')):
        parts = (root.name,) + f.relative_to(root).with_suffix('').parts
        names[f] = '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)
    return names


def imported_modules(f: Path, name: str, modules: set[str]) -> set[str]:
    """The package's modules that file ``f`` (module ``name``) imports anywhere in its code."""
    package = name.split('.') if f.name == '__init__.py' else name.split('.')[:-1]
    found = set()
    for node in ast.walk(ast.parse(f.read_text())):
        if isinstance(node, ast.Import):
            targets = [(a.name, []) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            module = '.'.join(base + (node.module.split('.') if node.module else []))
            targets = [(module, [a.name for a in node.names])]
        else:
            continue
        for module, names in targets:
            subs = [f'{module}.{n}' for n in names if f'{module}.{n}' in modules]
            found.update(subs if subs and len(subs) == len(names) else subs + [module])
    return {m for m in found if m in modules and m != name}


def import_graph(root: Path) -> dict[str, set[str]]:
    names = module_names(root)
    modules = set(names.values())
    return {name: imported_modules(f, name, modules) for f, name in names.items()}


def find_circle(graph: dict[str, set[str]]) -> list[str] | None:
    """One circle of ``graph`` (its modules in import order, the first repeated at the end)."""
    state, stack = {}, []

    def visit(n):
        state[n] = 'open'
        stack.append(n)
        for d in sorted(graph[n]):
            if state.get(d) == 'open':
                return stack[stack.index(d):] + [d]
            if d not in state and (circle := visit(d)):
                return circle
        state[n] = 'done'
        stack.pop()
        return None
    for n in sorted(graph):
        if n not in state and (circle := visit(n)):
            return circle
    return None


def test_the_graph_reads_function_level_and_relative_imports():
    graph = import_graph(PACKAGE)
    # a function-level import (the trainer cross-validates K only when asked to)
    assert 'star_ros.evaluation.choose_k' in graph['star_ros.nodes.trainer']
    # relative imports, two levels up, and `from . import module`
    assert 'star_ros.nodes.runtime' in graph['star_ros.nodes.sim.node']
    assert 'star_ros.sim.dataset' in graph['star_ros.nodes.sim.node']
    assert 'star_ros.demo.plots' in graph['star_ros.demo.report']


def test_find_circle_finds_a_circle_behind_a_function_level_import(tmp_path):
    pkg = tmp_path / 'pkg'
    pkg.mkdir()
    (pkg / '__init__.py').write_text('')
    (pkg / 'a.py').write_text('from .b import B\n')
    (pkg / 'b.py').write_text('class B:\n    def f(self):\n        from .a import f\n')
    assert find_circle(import_graph(pkg)) == ['pkg.a', 'pkg.b', 'pkg.a']


def test_no_import_circle_in_the_package():
    circle = find_circle(import_graph(PACKAGE))
    assert circle is None, 'import circle: ' + ' -> '.join(circle)

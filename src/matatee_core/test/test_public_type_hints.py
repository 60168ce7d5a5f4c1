"""Every public function of the core library hints its arguments (issue 15).

ruff enforces the return hints (ANN201, ANN204; ruff.toml), but its argument rule ANN001 also
covers private helpers, so the argument hints of public functions are checked here: a function
or method whose name has no leading underscore (or is a dunder such as __init__), at module
level or in a public class, needs a hint on every argument but self / cls. The subpackages
ruff.toml exempts from ANN201 (not hinted yet) are exempt here too, so one line there covers
both checks.
"""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
CORE = ROOT / 'src' / 'matatee_core' / 'matatee_core'


def _exempt_dirs() -> list[Path]:
    """The core subpackages ruff.toml exempts from ANN201."""
    ignores = tomllib.loads((ROOT / 'ruff.toml').read_text())['lint']['per-file-ignores']
    prefix = 'src/matatee_core/matatee_core/'
    return [
        ROOT / pattern.removesuffix('/**')
        for pattern, rules in ignores.items()
        if pattern.startswith(prefix) and pattern.endswith('/**') and 'ANN201' in rules
    ]


def _is_public(name: str) -> bool:
    return not name.startswith('_') or (name.startswith('__') and name.endswith('__'))


def _unhinted(fn: ast.FunctionDef | ast.AsyncFunctionDef, in_class: bool) -> list[str]:
    a = fn.args
    positional = a.posonlyargs + a.args
    static = any(isinstance(d, ast.Name) and d.id == 'staticmethod' for d in fn.decorator_list)
    if in_class and not static and positional:
        positional = positional[1:]  # self / cls
    missing = [arg.arg for arg in positional + a.kwonlyargs if arg.annotation is None]
    missing += [f'*{v.arg}' for v in (a.vararg, a.kwarg) if v is not None and v.annotation is None]
    return missing


def _public_functions(tree: ast.Module):
    """(function, in_class) for module-level functions and methods of public classes."""
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and _is_public(node.name):
            yield node, False
        elif isinstance(node, ast.ClassDef) and _is_public(node.name):
            for member in node.body:
                if isinstance(member, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    if _is_public(member.name):
                        yield member, True


def test_public_functions_hint_their_arguments():
    exempt = _exempt_dirs()
    problems = []
    for path in sorted(CORE.rglob('*.py')):
        if any(path.is_relative_to(d) for d in exempt):
            continue
        tree = ast.parse(path.read_text(), str(path))
        for fn, in_class in _public_functions(tree):
            missing = _unhinted(fn, in_class)
            if missing:
                where = path.relative_to(ROOT)
                problems.append(f'{where}:{fn.lineno} {fn.name}: {", ".join(missing)}')
    assert not problems, 'public functions with unhinted arguments:\n' + '\n'.join(problems)

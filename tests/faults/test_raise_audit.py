"""Every exit-1 path left in the code is one a user cannot reach (issue 11): a search of the raises.

The command line turns `jawcore.errors.InputError` into one line and exit 2; anything else is an
internal error (exit 1, traceback). This test finds every `raise` in the product's packages whose
exception is not an InputError (nor a KeyboardInterrupt: Ctrl-C, SIGTERM) and requires it to be
listed in docs/errors.md with the reason no user input can reach it. A new raise of another
class fails here until someone says why, in that table, or makes it an InputError; a row whose
raise is gone fails too, so the table stays the truth. The fault table (test_faults.py) checks
the other side: the bad inputs a user can give end in exit 2.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("jawcore", "capture", "replay", "pipeline", "jawlab")
USER_ROOTS = {"InputError", "KeyboardInterrupt"}
ROW = re.compile(r"^\|\s*`(?P<path>[^`]+)`\s*\|\s*`(?P<function>[^`]+)`\s*\|\s*`(?P<raised>[^`]+)`\s*\|(?P<why>[^|]+)\|")


def _sources() -> dict[str, ast.Module]:
    return {str(f.relative_to(ROOT)): ast.parse(f.read_text(), str(f))
            for pkg in PACKAGES for f in sorted((ROOT / pkg).rglob("*.py"))}


def _user_classes(trees: dict[str, ast.Module]) -> set[str]:
    """Names of the exception classes that are InputError or KeyboardInterrupt, by their bases."""
    bases = {}
    for tree in trees.values():
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef):
                bases[node.name] = [ast.unparse(b).rsplit(".", 1)[-1] for b in node.bases]
    user = set(USER_ROOTS)
    while True:
        more = {n for n, b in bases.items() if n not in user and user.intersection(b)}
        if not more:
            return user
        user |= more


def _error_makers(trees: dict[str, ast.Module]) -> set[str]:
    """Functions annotated to return an InputError (`section.fail(...)`, `user_os_error(...)`)."""
    return {node.name for tree in trees.values() for node in ast.walk(tree)
            if isinstance(node, ast.FunctionDef) and node.returns is not None
            and re.fullmatch(r"InputError( \| None)?", ast.unparse(node.returns))}


def internal_raises() -> set[tuple[str, str, str]]:
    """(path, enclosing function, what is raised) of every raise that is not a user error."""
    trees = _sources()
    user = _user_classes(trees) | _error_makers(trees)

    def is_user(exc: ast.expr) -> bool:
        if isinstance(exc, ast.BoolOp):  # `user_os_error(exc) or InputError(...)`
            return all(is_user(v) for v in exc.values)
        target = exc.func if isinstance(exc, ast.Call) else exc
        return ast.unparse(target).rsplit(".", 1)[-1] in user

    found = set()

    def visit(node: ast.AST, path: str, scope: str) -> None:
        for child in ast.iter_child_nodes(node):
            inner = child.name if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) else scope
            if isinstance(child, ast.Raise) and child.exc is not None and not is_user(child.exc):
                target = child.exc.func if isinstance(child.exc, ast.Call) else child.exc
                found.add((path, inner, ast.unparse(target)))
            visit(child, path, inner)

    for path, tree in trees.items():
        visit(tree, path, "<module>")
    return found


def documented_raises() -> dict[tuple[str, str, str], str]:
    rows = {}
    for line in (ROOT / "docs" / "errors.md").read_text().splitlines():
        m = ROW.match(line)
        if m:
            rows[(m["path"], m["function"], m["raised"])] = m["why"].strip()
    return rows


def test_every_internal_raise_is_documented_as_out_of_a_users_reach():
    found, documented = internal_raises(), documented_raises()
    undocumented = sorted(found - set(documented))
    assert not undocumented, (
        "raises of a class other than InputError, not in docs/errors.md's table (say there why no user "
        "input reaches each, or raise InputError naming the file): "
        + "; ".join(f"{p} {f}() raises {r}" for p, f, r in undocumented))
    stale = sorted(set(documented) - found)
    assert not stale, "rows of docs/errors.md whose raise is gone: " + "; ".join(map(str, stale))
    assert all(len(why) > 20 for why in documented.values()), "every row says why"

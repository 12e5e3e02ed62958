"""The layout's rules, checked on the source: imports run one way between the rooms
(CLI -> studies -> fit -> render -> scene -> base; captures beside the fit, readable by it) and
no module imports itself back through others. Function-level imports count too: a lazy import
is still a dependency."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "bumpfit"

# room -> the rooms it may import (besides itself)
ALLOWED = {
    "_base": set(),
    "_scene": {"_base"},
    "_render": {"_scene", "_base"},
    "_capture": {"_scene", "_base"},
    "_fit": {"_render", "_scene", "_capture", "_base"},
    "_study": {"_fit", "_render", "_scene", "_capture", "_base"},
    "top": {"_study", "_fit", "_render", "_scene", "_capture", "_base"},
}


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or (len(parts) == 2 and parts[1] in ALLOWED) else "top"


def imports_of(path: Path) -> set[str]:
    """Every bumpfit module that ``path`` imports, resolved to dotted names."""
    me = module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "bumpfit"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "bumpfit":
                continue
            for alias in node.names:       # `from . import x` may name a module
                sub = target + "." + alias.name
                is_module = (PACKAGE.parent / sub.replace(".", "/")).with_suffix(".py").exists()
                found.add(sub if is_module else target)
    return {f for f in found if f != me}


def graph() -> dict[str, set[str]]:
    return {module_name(p): imports_of(p) for p in PACKAGE.rglob("*.py")}


def test_every_module_is_in_a_room():
    g = graph()
    rooms = {room(m) for m in g}
    assert rooms <= set(ALLOWED), rooms - set(ALLOWED)
    assert len([r for r in rooms if r != "top"]) >= 3          # at least three subpackages
    top = sorted(m for m in g if room(m) == "top")
    assert top == ["bumpfit", "bumpfit._cli_fit", "bumpfit.cli"], top


def test_imports_follow_the_stated_direction():
    bad = []
    for module, targets in graph().items():
        for t in targets:
            if t == "bumpfit" and module != "bumpfit":
                bad.append(f"{module} imports the public API package (import from the rooms instead)")
            elif room(t) != room(module) and room(t) not in ALLOWED[room(module)]:
                bad.append(f"{module} ({room(module)}) imports {t} ({room(t)})")
    assert not bad, "\n".join(bad)


def test_no_import_cycle():
    g = graph()
    # a package's __init__ is imported whenever one of its modules is; modules here never
    # import their own package's __init__, so edges between plain modules are what matter
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for t in sorted(g.get(m, ())):
            if state.get(t) == "open":
                cycles.append(stack[stack.index(t):] + [t])
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = "done"
    for m in sorted(g):
        if m not in state:
            visit(m)
    assert not cycles, "\n".join(" -> ".join(c) for c in cycles)


def test_the_checker_sees_a_planted_violation(tmp_path, monkeypatch):
    """The rules can fail: a scene module importing the fit is reported."""
    fake = tmp_path / "bumpfit"
    (fake / "_scene").mkdir(parents=True)
    (fake / "_fit").mkdir()
    for d in (fake, fake / "_scene", fake / "_fit"):
        (d / "__init__.py").write_text("")
    (fake / "_scene" / "bad.py").write_text("def f():\n    from .._fit.loop import g\n")
    (fake / "_fit" / "loop.py").write_text("from .._scene.bad import f\n")
    monkeypatch.setattr(__import__(__name__), "PACKAGE", fake)
    with pytest.raises(AssertionError, match="_scene.bad"):
        test_imports_follow_the_stated_direction()
    with pytest.raises(AssertionError, match="->"):
        test_no_import_cycle()

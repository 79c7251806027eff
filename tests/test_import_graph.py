"""The import graph of the project's packages, read with ``ast`` (imports inside functions
count as much as those at the top of a module; issue 14 §1-§2):

- the master, ``testbench/`` (with its ``testbench/log/``), imports no rig (``rigs.*``), and
  nothing from ``controllers``, ``hil`` or ``plant_models``;
- ``controllers/`` and ``hil/`` import no private name (``_physical``, ``_zoh``, ...) of the
  master or of a rig;
- no cycle between packages (testbench, rigs.leg, rigs.biped, ..., controllers, hil,
  plant_models).

Strings that name modules (the registries' ``"module:object"`` entries) are not imports and
are not read here. The checker is also run on a small tree made for it, so a forbidden import
and a cycle are seen to fail.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("testbench", "rigs", "controllers", "hil", "plant_models")
MASTER_MAY_NOT = ("rigs", "controllers", "hil", "plant_models")


def _module_name(path: Path, root: Path) -> tuple[str, bool]:
    parts = list(path.relative_to(root).with_suffix("").parts)
    is_pkg = parts[-1] == "__init__"
    if is_pkg:
        parts = parts[:-1]
    return ".".join(parts), is_pkg


def imports(root: Path) -> list[tuple[str, str, str, int]]:
    """(importing module, imported module, imported name or "", line) for every import
    statement in the packages under ``root``, relative imports resolved."""
    out = []
    for top in PACKAGES:
        for path in sorted((root / top).rglob("*.py")) if (root / top).is_dir() else ():
            mod, is_pkg = _module_name(path, root)
            tree = ast.parse(path.read_text(), str(path))
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    out += [(mod, a.name, "", node.lineno) for a in node.names]
                elif isinstance(node, ast.ImportFrom):
                    if node.level:
                        base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                        base = base[: len(base) - node.level + 1]
                        target = ".".join(base + ([node.module] if node.module else []))
                    else:
                        target = node.module
                    out += [(mod, target, a.name, node.lineno) for a in node.names]
    return out


def package(module: str) -> str:
    """The node of the package graph a module belongs to: its top-level package, or for a
    rig its own package (rigs.leg, rigs.biped)."""
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "rigs" and len(parts) > 1 else parts[0]


def problems(root: Path) -> list[str]:
    found, edges = [], {}
    for src, target, name, line in imports(root):
        if target.split(".")[0] not in PACKAGES:
            continue
        full = f"{target}.{name}" if name and name != "*" else target
        where = f"{src.replace('.', '/')}.py:{line}"
        if src.split(".")[0] == "testbench" and target.split(".")[0] in MASTER_MAY_NOT:
            found.append(f"{where}: the master imports {full}")
        if src.split(".")[0] in ("controllers", "hil") and target.split(".")[0] in (
                "testbench", "rigs"):
            private = [p for p in full.split(".") if p.startswith("_") and p != "__init__"]
            if private:
                found.append(f"{where}: imports the private name {full}")
        a, b = package(src), package(full if name else target)
        if b.startswith("rigs.") or b == "rigs":
            b = package(target)
        if a != b and b != "rigs":
            edges.setdefault(a, set()).add(b)
    found += [f"package cycle: {' -> '.join(c)}" for c in cycles(edges)]
    return found


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Each elementary cycle found by a depth-first search (one per back edge)."""
    out, state, stack = [], {}, []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(edges.get(n, ())):
            if state.get(m) == 1:
                out.append(stack[stack.index(m):] + [m])
            elif m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(edges):
        if n not in state:
            visit(n)
    return out


def test_the_project_has_no_forbidden_import_and_no_package_cycle():
    assert problems(ROOT) == []


def test_the_graph_is_read_inside_functions_too():
    # the master's CLI reaches the rigs only through the registry: no import of them at all,
    # yet it imports its own modules inside functions (that part of the graph is read)
    inner = [(s, t) for s, t, _, _ in imports(ROOT) if s == "testbench.cli_run"]
    assert ("testbench.cli_run", "testbench.scenario") in inner
    assert ("testbench.cli_run", "testbench.log.mcap_log") in inner


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        p = tmp_path / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return tmp_path


def test_the_checker_fails_on_a_forbidden_import_a_private_name_and_a_cycle(tmp_path):
    root = _tree(tmp_path, {
        "testbench/__init__.py": "",
        "testbench/cli.py": "def f():\n    from rigs.leg.assemble import assemble\n",
        "rigs/__init__.py": "",
        "rigs/leg/__init__.py": "",
        "rigs/leg/assemble.py": "from controllers.lqr import make\n_physical = 1\n",
        "controllers/__init__.py": "",
        "controllers/lqr.py": "def g():\n    from rigs.leg.assemble import _physical\n",
    })
    found = problems(root)
    assert "testbench/cli.py:2: the master imports rigs.leg.assemble.assemble" in found
    assert "controllers/lqr.py:2: imports the private name rigs.leg.assemble._physical" in found
    assert any(f.startswith("package cycle: ") and "controllers" in f and "rigs.leg" in f
               for f in found), found
    assert len(found) == 3, found

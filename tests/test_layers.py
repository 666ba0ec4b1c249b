"""The package's layers only point down, read from its own imports (an ast walk of every module).

model -> sim -> control -> roa -> tune -> (emulator) -> drivers -> cli; ``runtime`` stands
alone on numpy; ``spec``, ``_pytree``, ``_types`` and ``xla`` are the ground floor. Every import
of a ``jaxacrobot`` module, at module level or inside a function, counts.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "jaxacrobot"

# floor of each top-level part; a module may import its own part and any lower floor
FLOORS = {
    "spec": 0, "_pytree": 0, "_types": 0, "xla": 0, "cache": 0, "distributed": 0, "__init__": 0, "__main__": 9,
    "model": 1,
    "sim": 2,
    "control": 3,
    "roa": 4,
    "tune": 5,
    "emulator": 6,
    "drivers": 7,
    "cli": 8,
}
GROUND = {"spec", "_pytree", "_types", "xla", "cache", "distributed"}
RUNTIME_OK = {"runtime"}  # what runtime may import of the package: itself only


def _part(module: str) -> str:
    """``jaxacrobot.model.plant`` -> ``model``; ``jaxacrobot`` (or a name it defines) -> ``__init__``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and (parts[1] in FLOORS or parts[1] == "runtime") else "__init__"


def _imports(path: Path) -> list[tuple[str, int]]:
    """Every ``jaxacrobot`` module a file imports, with the line."""
    tree = ast.parse(path.read_text(), str(path))
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    here = ".".join(rel.parts if rel.name != "__init__" else rel.parts[:-1])
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names if a.name.split(".")[0] == "jaxacrobot"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = here.split(".")[: len(here.split(".")) - node.level + (rel.name == "__init__")]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "jaxacrobot":
                continue
            if mod == "jaxacrobot":  # from jaxacrobot import model -> the subpackage
                out += [(f"jaxacrobot.{a.name}", node.lineno) for a in node.names]
            else:
                out.append((mod, node.lineno))
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in (
                "import_module", "__import__"):
            out.append(("<dynamic import>", node.lineno))
    return out


def _modules():
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def test_every_part_has_a_floor():
    parts = {p.relative_to(PACKAGE).parts[0].removesuffix(".py") for p in _modules()}
    assert parts <= set(FLOORS) | {"runtime"}, parts - set(FLOORS)


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_point_down(path):
    me = path.relative_to(PACKAGE).parts[0].removesuffix(".py")
    bad = []
    for mod, line in _imports(path):
        if mod == "<dynamic import>":
            if me != "__init__":  # the top-level package loads subpackages lazily, by name
                bad.append(f"line {line}: import_module/__import__ hides an import")
            continue
        target = _part(mod)
        if me == "runtime" or target == "runtime":
            if me == "runtime" and target != "runtime":
                bad.append(f"line {line}: runtime imports {mod} (runtime stands alone on numpy)")
            continue
        if target == me or target in GROUND or me == "__init__":
            continue
        if FLOORS[target] >= FLOORS[me]:
            bad.append(f"line {line}: {me} (floor {FLOORS[me]}) imports {mod} (floor {FLOORS[target]})")
    assert not bad, "\n".join(bad)


def test_ground_floor_imports_nothing_above_it():
    for name in GROUND:
        path = PACKAGE / f"{name}.py"
        targets = {_part(m) for m, _ in _imports(path)}
        assert targets <= GROUND | {"__init__"}, (name, targets)
    # the config loader and the compiler options import without JAX (entry points set XLA's
    # options before JAX starts)
    for name in ("spec", "xla"):
        assert "jax" not in {n.split(".")[0] for n in _third_party(PACKAGE / f"{name}.py")}, name


def _third_party(path: Path) -> set[str]:
    """Modules a file imports at module level (what importing it loads)."""
    tree = ast.parse(path.read_text())
    out = set()
    for node in tree.body:
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            out.add(node.module)
    return out


def test_no_package_imports_inside_functions_below_the_cli():
    """Function-local imports of the package hide an upward dependency or a cycle; only the
    CLI (start-up speed), the lazy top-level package and a lazy subpackage's ``__getattr__``
    (loading its own modules on first access: ``jaxacrobot.drivers``) keep them."""
    bad = []
    for path in _modules():
        me = path.relative_to(PACKAGE).parts[0].removesuffix(".py")
        if me in ("cli", "__init__", "__main__"):
            continue
        rel = path.relative_to(PACKAGE)
        own = "jaxacrobot." + ".".join(rel.parts[:-1]) if rel.name == "__init__.py" else None
        tree = ast.parse(path.read_text())
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                if fn.name == "__getattr__" and own and all(
                        isinstance(n, ast.ImportFrom) and n.module == own
                        for n in ast.walk(fn) if isinstance(n, (ast.Import, ast.ImportFrom))):
                    continue
                for node in ast.walk(fn):
                    if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("jaxacrobot")):
                        bad.append(f"{path.relative_to(PACKAGE)}:{node.lineno} {node.module}")
                    elif isinstance(node, ast.Import) and any(a.name.startswith("jaxacrobot") for a in node.names):
                        bad.append(f"{path.relative_to(PACKAGE)}:{node.lineno}")
    assert not bad, "\n".join(bad)

"""The runtime must run on a computer with only the standard library and numpy."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

from rt_helpers import REPO_ROOT, subprocess_env

RUNTIME_DIR = REPO_ROOT / "jaxacrobot" / "runtime"
MODULES = sorted(p.stem for p in RUNTIME_DIR.glob("*.py"))


def test_import_in_fresh_interpreter_loads_no_jax():
    """Import every runtime module in a fresh interpreter; then jax (and scipy, and any other
    part of jaxacrobot) must be absent from sys.modules."""
    names = ["jaxacrobot.runtime"] + [f"jaxacrobot.runtime.{m}" for m in MODULES
                                      if m != "__init__"]
    code = (
        "import importlib, json, sys\n"
        f"for name in {names!r}:\n"
        "    importlib.import_module(name)\n"
        "print(json.dumps(sorted(sys.modules)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=subprocess_env(), cwd=REPO_ROOT, timeout=60, check=True)
    loaded = set(json.loads(out.stdout.strip().splitlines()[-1]))
    assert "jax" not in loaded, "importing jaxacrobot.runtime pulled in jax"
    # (pickle itself is loaded by numpy; our own sources are checked by the AST test below.)
    for banned in ("jax", "jaxlib", "scipy", "control", "optax", "matplotlib"):
        assert not any(m == banned or m.startswith(banned + ".") for m in loaded), banned
    ours = {m for m in loaded if m == "jaxacrobot" or m.startswith("jaxacrobot.")}
    assert all(m == "jaxacrobot" or m.startswith("jaxacrobot.runtime") for m in ours), ours


def _imports(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield 0, alias.name
        elif isinstance(node, ast.ImportFrom):
            yield node.level, node.module or ""


def test_sources_import_only_stdlib_numpy_and_siblings():
    allowed = set(sys.stdlib_module_names) - {"pickle", "marshal", "shelve", "copyreg"}
    for path in RUNTIME_DIR.glob("*.py"):
        for level, name in _imports(path):
            if level:
                assert level == 1, f"{path.name}: relative import beyond runtime/: {name}"
                continue
            top = name.split(".")[0]
            assert top == "numpy" or top in allowed, f"{path.name} imports {name}"

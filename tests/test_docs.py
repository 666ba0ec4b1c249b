"""Every Python block of README.md and docs/*.md runs as written.

A file's blocks run in order in one fresh interpreter (one namespace, as a reader follows
the page), in a scratch working directory that links the repository's ``experiments/`` (so
paths read as they do from the repository root, and nothing a block writes lands in it). A
block whose first line is ``# not run: <reason>`` is skipped (hardware, a long run); the
reason must be given. Docs never point outside the repository.
"""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
_BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def _blocks(page: Path) -> list[str]:
    return [m.group(1) for m in _BLOCK.finditer(page.read_text())]


_PRELUDE = """
import os
os.environ.setdefault("MPLBACKEND", "Agg")
"""


@pytest.mark.parametrize("page", [p for p in PAGES if _blocks(p)], ids=lambda p: p.name)
def test_python_blocks_run(page, tmp_path):
    blocks = _blocks(page)
    run = []
    for i, code in enumerate(blocks):
        first = code.strip().splitlines()[0] if code.strip() else ""
        if first.startswith("# not run"):
            assert re.match(r"# not run: \S", first), f"{page.name} block {i}: say why it is not run"
            continue
        run.append(f"# --- block {i}\n{code}")
    (tmp_path / "experiments").symlink_to(ROOT / "experiments")
    script = tmp_path / "blocks.py"
    script.write_text(_PRELUDE + "\n".join(run) + "\nprint('DOCS-OK')\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, env=env,
                         timeout=900)
    assert out.returncode == 0 and "DOCS-OK" in out.stdout, f"{page.name}:\n{out.stderr[-3000:]}"


def test_docs_name_no_file_outside_the_repository():
    bad = []
    for page in [*PAGES, *sorted((ROOT / "jaxacrobot").rglob("*.py"))]:
        text = page.read_text()
        for needle in ("DESIGN.md", "STYLE.md", "../shared", "shared/paper"):
            if needle in text:
                bad.append(f"{page.relative_to(ROOT)}: {needle}")
    assert not bad, bad


def test_relative_links_resolve():
    bad = []
    for page in PAGES:
        for target in re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", page.read_text()):
            if not (page.parent / target).exists():
                bad.append(f"{page.relative_to(ROOT)} -> {target}")
    assert not bad, bad


def test_blocks_marked_not_run_are_rare():
    marked = sum(code.strip().startswith("# not run") for p in PAGES for code in _blocks(p))
    total = sum(len(_blocks(p)) for p in PAGES)
    assert total and marked <= max(2, total // 4), json.dumps({"marked": marked, "total": total})

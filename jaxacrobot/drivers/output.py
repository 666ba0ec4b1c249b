"""Everything a driver writes: outputs all at once, and progress bars on stderr."""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Union

from jaxacrobot.distributed import is_writer

__all__ = ["write_outputs", "staging_folder", "json_bytes", "Progress"]

#: A file's content: bytes, or a function that writes the file at the path it is given.
Content = Union[bytes, Callable[[Path], None]]


def json_bytes(doc, indent: int | None = 1) -> bytes:
    """A JSON document as UTF-8 bytes with a final newline."""
    return (json.dumps(doc, indent=indent) + "\n").encode()


def staging_folder(out_dir, kind: str = "tmp") -> Path | None:
    """A new temporary folder beside ``out_dir`` (``.NAME.KIND-*``) for files that move into it
    later, or None on a process that does not write (:mod:`jaxacrobot.distributed`).

    Raises:
        ValueError: ``out_dir`` exists and is not a directory.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out: {out} exists and is not a directory")
    if not is_writer():
        return None
    out.parent.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=f".{out.name}.{kind}-", dir=out.parent))


def write_outputs(out_dir, files: dict[str, Content]) -> None:
    """Write ``{relative path: content}`` into ``out_dir``, all or nothing.

    Every file is written into a temporary folder beside ``out_dir`` first (names may contain
    sub-folders, ``maps/q45/roa.json``); only when all of them succeeded are they moved into
    place: a new ``out_dir`` by one rename, an existing one file by file (files of the folder
    that are not written stay). A failure leaves ``out_dir`` as it was. When several processes
    run the command (:mod:`jaxacrobot.distributed`), only process 0 writes; the others return.

    Raises:
        ValueError: ``out_dir`` exists and is not a directory.
    """
    out = Path(out_dir)
    tmp = staging_folder(out)
    if tmp is None:
        return
    try:
        for name, content in files.items():
            target = tmp / name
            target.parent.mkdir(parents=True, exist_ok=True)
            if callable(content):
                content(target)
            else:
                target.write_bytes(content)
        if not out.exists():
            os.replace(tmp, out)
            return
        for name in files:
            (out / name).parent.mkdir(parents=True, exist_ok=True)
            os.replace(tmp / name, out / name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


class Progress:
    """A one-line progress bar on stderr with the rate and the time left (only on a terminal).

    Call it with ``(done, total)`` and an optional text; :meth:`close` ends the line.

    Args:
        label: what is running.
        unit: what ``done`` counts (shown after the counts).
        enabled: force on or off (default: when stderr is a terminal).
    """

    def __init__(self, label: str, unit: str = "", enabled: bool | None = None):
        self.label, self.unit = label, unit
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.t0 = time.perf_counter()
        self.shown = False
        self._last = -1.0

    def __call__(self, done: int, total: int, text: str = "") -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if done < total and now - self._last < 0.1:
            return
        self._last = now
        frac = done / max(total, 1)
        bar = "#" * int(25 * frac)
        elapsed = now - self.t0
        rate = done / elapsed if elapsed > 0 else 0.0
        left = (total - done) / rate if rate > 0 else float("nan")
        eta = "" if not done or done >= total else f", {left:.0f} s left"
        unit = f" {self.unit}" if self.unit else ""
        sys.stderr.write(f"\r{self.label} [{bar:<25s}] {done}/{total}{unit} ({rate:.3g}/s{eta}) {text}\033[K")
        sys.stderr.flush()
        self.shown = True

    def close(self) -> None:
        if self.enabled and self.shown:
            sys.stderr.write("\n")
            self.shown = False

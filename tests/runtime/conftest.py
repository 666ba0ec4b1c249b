"""Fixtures for the numpy-only runtime tests: example artifacts and a deterministic clock."""

from __future__ import annotations

from pathlib import Path

import pytest
from rt_helpers import FakeClock, make_doc

from jaxacrobot.runtime import write_artifact


@pytest.fixture
def fake_clock():
    return FakeClock()


@pytest.fixture(params=[("lqr", "pneumatic"), ("hinf", "pneumatic"), ("lqr", "torque"),
                        ("hinf", "torque")], ids=lambda p: "-".join(p))
def any_doc(request):
    return make_doc(*request.param)


@pytest.fixture
def artifact_file(tmp_path):
    def _write(doc: dict, name: str = "controller.json") -> Path:
        path = tmp_path / name
        write_artifact(doc, path)
        return path

    return _write

"""Helpers shared by the runtime tests (imported as ``rt_helpers``; fixtures are in conftest)."""

from __future__ import annotations

import copy
import os
from pathlib import Path

import numpy as np

from jaxacrobot.runtime import BalanceRuntime, SensorFrame, from_document
from jaxacrobot.runtime._examples import example_document
from jaxacrobot.runtime.artifact import discretize

REPO_ROOT = Path(__file__).resolve().parents[2]


class FakeClock:
    """A clock that advances only when told to (or by ``tick`` per call)."""

    def __init__(self, start: float = 100.0, tick: float = 0.0):
        self.now = start
        self.tick = tick

    def __call__(self) -> float:
        t = self.now
        self.now += self.tick
        return t

    def advance(self, dt: float) -> None:
        self.now += dt


def subprocess_env() -> dict[str, str]:
    """Environment for a child Python that imports this checkout's jaxacrobot."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")]).rstrip(
        os.pathsep
    )
    return env


def make_doc(controller: str = "lqr", actuator: str = "pneumatic", **kw) -> dict:
    """A fresh (deep-copied) example document."""
    return copy.deepcopy(example_document(controller, actuator, **kw))


def runtime_for(doc: dict, clock=None) -> BalanceRuntime:
    """A runtime on ``doc`` with a frozen clock (no overruns) unless one is given."""
    art = from_document(doc, verify_checksum=False)
    return BalanceRuntime(art, clock=FakeClock() if clock is None else clock)


def linear_doc(A, B, C, D, actuator="pneumatic", **limits) -> dict:
    """An example document with the continuous controller (A, B, C, D), discretized by ZOH."""
    doc = make_doc("lqr", actuator)
    A, B, C, D = (np.asarray(m, dtype=float) for m in (A, B, C, D))
    dt = doc["controller"]["dt"]
    Ad, Bd, Cd, Dd = discretize(A, B, C, D, dt, "zoh")
    doc["controller"] = {
        "kind": "linear", "A": A.tolist(), "B": B.tolist(), "C": C.tolist(), "D": D.tolist(),
        "x_eq": doc["controller"]["x_eq"], "u_eq": doc["controller"]["u_eq"],
        "discrete": {"method": "zoh", "dt": dt, "Ad": Ad.tolist(), "Bd": Bd.tolist(),
                     "Cd": Cd.tolist(), "Dd": Dd.tolist()},
    }
    doc["limits"].update(limits)
    return doc


def unstable_doc() -> dict:
    """A 2-state controller whose state overflows within ~40 steps (tests NaN handling)."""
    return linear_doc(2e4 * np.eye(2), [[1.0, 0, 0, 0], [2.0, 0, 0, 0]], [[1.0, -1.0]], np.zeros((1, 4)))


def eq_frame(doc: dict, t: float = 0.0, dq1: float = 0.0, dq2: float = 0.0):
    """A sensor frame at the set point (plus offsets) with mid-range pressures."""
    x = doc["controller"]["x_eq"]
    return SensorFrame(t, x[0] + dq1, x[1] + dq2, 3.0e5, 2.5e5)

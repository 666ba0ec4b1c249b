"""Latency of one BalanceRuntime.step (numpy-only runtime), with a naive numpy baseline.

Measures each step individually with ``time.perf_counter_ns`` over a trajectory near the set
point, for the paper's four-state LQR and for a 19-state dynamic (H-infinity-sized) controller,
both with the pneumatic force loop. The baseline is a direct numpy transcription of the same
formulas (small arrays per step, ``np.clip``, numpy scalars), measured in the same run on the
same frames, and checked to compute the same commands.

Controls for the machine, same harness: ``noop_*`` times a call that does nothing, and
``spin5us_*`` a 5 us busy wait -- as exposed to preemption as a step is. When ``spin5us_p999_us``
is far above 5 us the host is oversubscribed (see ``load_avg_1min`` vs ``cpu_count``) and the
p99.9 figures measure the scheduler, not the runtime.

Garbage collector: the ``lqr_*`` / ``hinf_*`` figures are measured with the collector set up
as the loop runner sets it by default (``LoopConfig(gc_freeze=True, gc_disable=True)``: heap
frozen, automatic collection off during the timed loop); ``*_gcdefault_*`` repeat the
measurement with Python's default collector (enabled, nothing frozen). Every sample is in
every statistic; nothing is filtered.

Prints exactly one JSON line. Targets: median <= 10 us (LQR), <= 20 us (19 states),
p99.9 <= 100 us.

Usage: python experiments/benchmarks/runtime_latency.py [--samples N]
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import platform
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))

from jaxacrobot.runtime import BalanceRuntime, SensorFrame, write_artifact  # noqa: E402
from jaxacrobot.runtime._examples import example_document  # noqa: E402

from _record import record  # noqa: E402


class NaiveNumpyRuntime:
    """The same control law written the obvious numpy way (the baseline; no safety checks)."""

    def __init__(self, doc):
        self.x_eq = np.array(doc["controller"]["x_eq"])
        self.u_eq = doc["controller"]["u_eq"]
        self.lim = doc["limits"]
        c = doc["controller"]
        self.linear = c["kind"] == "linear"
        if self.linear:
            d = c["discrete"]
            self.Ad, self.Bd = np.array(d["Ad"]), np.array(d["Bd"])
            self.Cd, self.Dd = np.array(d["Cd"]), np.array(d["Dd"])
            self.xk = np.zeros(self.Ad.shape[0])
        else:
            self.K = np.ravel(c["K"])
        self.w = 2 * np.pi * doc["velocity_filter"]["cutoff_hz"]
        self.cyl = doc["actuator"]["cylinder"]
        self.pn = doc["actuator"]["pneumatic"]
        self.fl = doc["actuator"]["force_loop"]
        self.prev = None
        self.qdot = np.zeros(2)

    def step(self, frame):
        q = np.array([frame.q1, frame.q2])
        if self.prev is not None:
            dt = frame.t - self.prev[0]
            decay = np.exp(-self.w * dt)
            self.qdot = decay * self.qdot + (1 - decay) * (q - self.prev[1]) / dt
        self.prev = (frame.t, q)
        y = np.concatenate([q, self.qdot]) - self.x_eq
        if self.linear:
            du = (self.Cd @ self.xk + self.Dd @ y)[0]
            self.xk = self.Ad @ self.xk + self.Bd @ y
            torque = self.u_eq + du
        else:
            torque = self.u_eq - self.K @ y
        torque = np.clip(torque, -self.lim["torque_max"], self.lim["torque_max"])
        cy, pn, fl = self.cyl, self.pn, self.fl
        s = frame.q2 + np.arctan(cy["A"] / cy["B"]) - np.arctan(cy["D"] / cy["E"])
        S = np.sqrt(cy["C"] ** 2 + cy["F"] ** 2 - 2 * cy["C"] * cy["F"] * np.cos(s))
        J = cy["C"] * cy["F"] * np.sin(s) / S
        x = S - cy["S0"]
        xdot = J * self.qdot[1]
        V = np.array([pn["A1"] * x + pn["V10"], pn["A2"] * (cy["stroke"] - x) + pn["V20"]])
        Vdot = np.array([pn["A1"], -pn["A2"]]) * xdot
        P = np.array([frame.p1, frame.p2])
        A = np.array([pn["A1"], pn["A2"]])
        F = P @ (A * [1, -1]) - pn["P0"] * pn["A0"]
        k1 = pn["k"] * pn["R_gas"] * pn["T"] * pn["c1"]
        kg = V[0] * V[1] / (A[0] * V[1] + A[1] * V[0])
        ff = np.sum(np.array([1, -1]) * P * Vdot * A / V)
        u = kg * (-(fl["kp"] / k1) * (F - torque / J) + fl["kv"] * pn["k"] / k1 * ff)
        return float(np.clip(u, -self.lim["valve_max"], self.lim["valve_max"])), float(torque)


def _frames(doc, n, seed=0):
    rng = np.random.default_rng(seed)
    x = doc["controller"]["x_eq"]
    i = np.arange(n)
    t = 1.0 + 1e-3 * i
    q1 = x[0] + 0.1 * np.sin(i / 300) + 1e-3 * rng.standard_normal(n)
    q2 = x[1] + 0.3 * np.sin(i / 170) + 1e-3 * rng.standard_normal(n)
    p1 = 3e5 + 5e4 * np.sin(i / 90)
    p2 = 2.5e5 - 5e4 * np.sin(i / 110)
    return [SensorFrame(*map(float, v)) for v in zip(t, q1, q2, p1, p2)]


def _time_steps(step, frames, on_fault=None):
    """Per-call latency (ns) of step(frame) over frames."""
    out = np.empty(len(frames), dtype=np.int64)
    pc = time.perf_counter_ns
    for k, f in enumerate(frames):
        a = pc()
        step(f)
        out[k] = pc() - a
        if on_fault is not None:
            on_fault()
    return out


def _stats(ns):
    us = ns / 1e3
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "p999_us": float(np.percentile(us, 99.9)), "max_us": float(us.max())}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=200_000)
    ap.add_argument("--baseline-samples", type=int, default=50_000)
    args = ap.parse_args()

    result: dict = {"benchmark": "runtime_latency", "samples": args.samples,
                    "baseline_samples": args.baseline_samples}
    # The harness itself: timing a call that does nothing. Its tail is the machine's (scheduler
    # preemption, interrupts), not the runtime's; compare it with the p99.9 figures.
    # A busy wait of a step's length (5 us) has the same exposure to preemption as a step.
    frames_noop = [None] * args.samples
    for k, v in _stats(_time_steps(lambda f: None, frames_noop)).items():
        result[f"noop_{k}"] = v
    pc = time.perf_counter_ns

    def spin(_f, ns=5_000):
        end = pc() + ns
        while pc() < end:
            pass

    for k, v in _stats(_time_steps(spin, frames_noop)).items():
        result[f"spin5us_{k}"] = v
    result["cpu_count"] = os.cpu_count()
    result["load_avg_1min"] = os.getloadavg()[0]
    result["gc_mode"] = "frozen+disabled (run_loop defaults); *_gcdefault_*: Python defaults"

    with tempfile.TemporaryDirectory() as tmp:
        for name, ctrl in (("lqr", "lqr"), ("hinf", "hinf")):
            doc = example_document(ctrl, "pneumatic", n_states=19)
            path = os.path.join(tmp, f"{name}.json")
            write_artifact(doc, path)
            rt = BalanceRuntime.from_file(path)
            frames = _frames(doc, args.samples)

            # The baseline computes the same commands (checked on the first 2000 frames, with a
            # frozen clock so that a scheduler hiccup cannot trip the overrun check).
            check = BalanceRuntime(rt.artifact, clock=lambda: 0.0)
            naive = NaiveNumpyRuntime(doc)
            for f in frames[:2000]:
                cmd, (valve, torque) = check.step(f), naive.step(f)
                assert not cmd.safe, cmd
                assert math.isclose(cmd.torque, torque, rel_tol=1e-9, abs_tol=1e-12)
                assert math.isclose(cmd.valve, valve, rel_tol=1e-9, abs_tol=1e-12)

            trips = []

            def _rearm():
                if rt.fault is not None:  # an overrun (> max_step_s) latches; count, re-arm
                    trips.append(str(rt.fault))
                    rt.reset()

            # Python's default collector (enabled, nothing frozen)
            rt.reset()
            _time_steps(rt.step, frames[:5000], _rearm)  # warm-up
            rt.reset()
            trips.clear()
            ns_gcdefault = _time_steps(rt.step, frames, _rearm)
            trips_gcdefault = len(trips)

            rt.reset()
            gc.collect()
            gc.freeze()  # as the loop runner does by default (gc_freeze, gc_disable)
            gc.disable()
            try:
                _time_steps(rt.step, frames[:5000], _rearm)  # warm-up
                rt.reset()
                trips.clear()
                ns = _time_steps(rt.step, frames, _rearm)
                naive = NaiveNumpyRuntime(doc)
                _time_steps(naive.step, frames[:2000])
                naive = NaiveNumpyRuntime(doc)
                ns_naive = _time_steps(naive.step, frames[: args.baseline_samples])
            finally:
                gc.enable()
                gc.unfreeze()

            for k, v in _stats(ns).items():
                result[f"{name}_{k}"] = v
            for k, v in _stats(ns_gcdefault).items():
                result[f"{name}_gcdefault_{k}"] = v
            result[f"{name}_gcdefault_safe_trips"] = trips_gcdefault
            for k, v in _stats(ns_naive).items():
                result[f"naive_{name}_{k}"] = v
            result[f"{name}_speedup_median"] = (
                result[f"naive_{name}_median_us"] / result[f"{name}_median_us"])
            result[f"{name}_safe_trips"] = len(trips)
            if name == "hinf":
                result["hinf_states"] = rt.artifact.controller.n_states

    result["targets_met"] = bool(
        result["lqr_median_us"] <= 10 and result["hinf_median_us"] <= 20
        and result["lqr_p999_us"] <= 100 and result["hinf_p999_us"] <= 100)
    result["load_avg_1min_end"] = os.getloadavg()[0]
    result["python"] = platform.python_version()
    result["numpy"] = np.__version__
    result["machine"] = platform.machine()
    record("runtime_latency", result)


if __name__ == "__main__":
    main()

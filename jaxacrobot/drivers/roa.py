"""One region-of-attraction experiment: ``jaxacrobot roa CONFIG --out DIR``.

:class:`RoaSpec` is the whole experiment as domain objects (a TOML config maps onto it with
:func:`jaxacrobot.spec.load`); :func:`run_roa` builds the plant and the controller, finds the
closed loop's rest point and a certificate, sweeps the grid and returns the ``roa.json``
document. Config schema (every table but ``[model]`` and ``[controller]`` is optional)::

    name = "fig3_wheel_r0.625"        # optional label
    [model]            # preset = "spong" | "wheeled" | "robot", then any AcrobotParams field;
    preset = "wheeled" # the robot's actuator: [model.actuator.linkage|chambers|loop] tables
    r = 0.625
    [setpoint]         # link-1 set point (deg); the robot's balance point (model.equilibrium);
    q1_deg = 45.0      # Spong's and the wheeled Acrobot balance upright (leave it out, or 90)
    [plant]            # fidelity = "ideal" (4 states) | "lag" (5) | "pneumatic" (6, the robot)
    fidelity = "lag"
    mass_scale = 1.0   # model error: the simulated plant's m1, m2 are this times the model's
    inertia_scale = 1.0  # (I1, I2 likewise); controllers are designed on the model
    [controller]       # kind = "state_feedback" (K = [...]), "lqr" (Q = [diag] or [[rows]],
    kind = "lqr"       # R = ...; 5 entries: the torque-lag design) or "hinf" (the robot; see
    Q = [15.0, 15.0, 1.0, 1.0, 1.0]   # control.designs.Hinf: q1_range_deg, points, margin,
    R = 0.1            # order, and a [controller.weights] table of cutoffs fc1, fc2, fh, fn ...)
    [grid]             # [start, stop, step] in degrees, offsets from the set point, stop inclusive
    q1_deg = [-180, 180, 10]
    q2_deg = [-180, 180, 10]
    [criteria]
    horizon_s = 20.0
    tolerance_deg = 5.0
    limit_deg = 720.0
    reference = "set_point"  # or "rest": measure against where the closed loop rests
    [sim]
    dt = 0.0005        # RK4 step (s)
    devices = 0        # 0 = all devices
    early_retirement = true   # false: every initial condition runs to the horizon
    fragility_rad = 1e-9      # rerun from q1 + this and q2 + this; cells that flip are fragile (0 = skip)
    [proof]            # the proven inner set beside the certificate's (needs sim.early_retirement):
    kind = "band"      # "band": the certificate's alone; "layers": roa.prove_basin's layers of
    max_ratio = 400.0  # decrease beyond it, up to this many times its level (minutes; kept by drivers.memo)
"""

import dataclasses
import math
import time
from typing import NamedTuple

import jax
import numpy as np

from jaxacrobot.control.controllers import Controller, to_dict
from jaxacrobot.control.designs import LQR, Design, Hinf, design_hinf, hinf_controller
from jaxacrobot.drivers import memo
from jaxacrobot.model.equilibria import SetPoint
from jaxacrobot.model.params import AcrobotParams
from jaxacrobot.model.plant import Plant, PlantSpec, make_plant
from jaxacrobot.model.presets import PRESETS
from jaxacrobot.roa.basin import DEFAULT_RATIO, prove_basin
from jaxacrobot.roa.certificate import certify
from jaxacrobot.roa.fragile import compare, count_range, perturbed
from jaxacrobot.roa.grid import GridSpec, make_grid
from jaxacrobot.roa.rest import rest_point
from jaxacrobot.roa.response import push_response
from jaxacrobot.roa.sweep import Criteria, SimOptions, compile_ahead, sweep
from jaxacrobot.roa.volume import proven_section
from jaxacrobot.sim.integrate import whole_steps
from jaxacrobot.spec import FieldError, dump

__all__ = ["RoaSpec", "ProofOptions", "Setup", "setup", "Reference", "reference", "run_roa", "response_document",
           "model_document", "design_document", "proven_layers", "layers_document", "map_section"]


@dataclasses.dataclass(frozen=True)
class ProofOptions:
    """The ``[proof]`` table: which proven inner set a map or a volume records.

    Attributes:
        kind: ``"band"``, the early-retirement certificate's set (inside the tolerance band);
            ``"layers"``, also the larger set that :func:`jaxacrobot.roa.basin.prove_basin` proves
            by layers of decrease beyond it (minutes on Spong's loop).
        max_ratio: with ``"layers"``, the largest level tried over the certificate's (> 1).
        lyapunov: the quadratic ``V`` the recorded set is proven for: ``"equation"``, the
            early-retirement certificate's (the discrete Lyapunov equation's); ``"shaped"``, one
            shaped by gradient to cover more of the ``[volume]`` box
            (:func:`jaxacrobot.roa.shape.shape_lyapunov`; volume configs only), proven alike;
            ``"union"``, both sets (each proven as ``kind`` says) and their union, the sublevel
            set of the piecewise-quadratic ``min(V_eq / c_eq, V_shaped / c_shaped)``
            (:func:`jaxacrobot.roa.volume.certified_union`; volume configs only).
    """

    kind: str = "band"
    max_ratio: float = 400.0
    lyapunov: str = "equation"

    def __post_init__(self):
        if self.kind not in ("band", "layers"):
            raise FieldError("ProofOptions", "kind", f"expected \"band\" or \"layers\", got {self.kind!r}")
        if self.lyapunov not in ("equation", "shaped", "union"):
            raise FieldError("ProofOptions", "lyapunov",
                             f"expected \"equation\", \"shaped\" or \"union\", got {self.lyapunov!r}")
        r = self.max_ratio
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not (math.isfinite(r) and r > 1):
            raise FieldError("ProofOptions", "max_ratio", f"expected a number > 1, got {r!r}")
        object.__setattr__(self, "max_ratio", float(r))


@dataclasses.dataclass(frozen=True, kw_only=True)
class RoaSpec:
    """A region-of-attraction experiment (see the module docstring for the TOML form).

    Attributes:
        model: the design model (:class:`~jaxacrobot.model.AcrobotParams`; config presets
            ``spong``, ``wheeled``, ``robot``).
        controller: the controller design (:class:`~jaxacrobot.control.designs.Gains`,
            :class:`~jaxacrobot.control.designs.LQR` or :class:`~jaxacrobot.control.designs.Hinf`).
        setpoint: the link-1 set point.
        plant: the simulated plant (fidelity, model error).
        grid: the initial conditions.
        criteria: the paper's criteria.
        sim: the integration.
        proof: the proven inner set recorded beside the certificate's.
        name: a label for outputs.
    """

    model: AcrobotParams = dataclasses.field(metadata={"presets": PRESETS})
    controller: Design
    setpoint: SetPoint = SetPoint()
    plant: PlantSpec = PlantSpec()
    grid: GridSpec = GridSpec()
    criteria: Criteria = Criteria()
    sim: SimOptions = SimOptions()
    proof: ProofOptions = ProofOptions()
    name: str = ""

    def __post_init__(self):
        robot = self.model.actuator is not None
        q1 = self.setpoint.q1_deg
        if robot and q1 is None:
            raise FieldError("", "setpoint.q1_deg", "required for the robot (e.g. 30, 45, 60)")
        if not robot and q1 not in (None, 90.0):
            raise FieldError("", "setpoint.q1_deg", "Spong's and the wheeled Acrobot balance upright only (90)")
        if self.plant.fidelity != "ideal" and not robot:
            raise FieldError("", "plant.fidelity", f"{self.plant.fidelity!r} needs the robot preset (its actuator)")
        if isinstance(self.controller, Hinf) and not robot:
            raise FieldError("", "controller.kind", "hinf needs the robot preset")
        states = self.controller.states
        if states == 5 and not robot:
            key = "controller.Q" if isinstance(self.controller, LQR) else "controller.K"
            raise FieldError("", key, "a 5-state design needs the torque-lag plant of the robot preset")
        if states == 5 and self.plant.fidelity == "ideal":
            key = "controller.Q" if isinstance(self.controller, LQR) else "controller.K"
            raise FieldError("", key, "a 5-state design measures tau2, which the ideal-torque plant lacks "
                             "(use the lag or pneumatic plant)")
        try:
            whole_steps(self.criteria.horizon_s, self.sim.dt, "sim.dt")
        except ValueError as err:
            raise FieldError("", "sim.dt", str(err).split(": ", 1)[1]) from None
        if self.proof.lyapunov in ("shaped", "union") and not self._box:
            raise FieldError("", "proof.lyapunov", f"\"{self.proof.lyapunov}\" shapes V for a [volume] box: "
                             "volume configs only")

    _box = False  # a [volume] box to shape V for (VolumeSpec)

    @property
    def q1(self) -> float | None:
        """The set point (rad), None for upright: Spong's and the wheeled Acrobot (no actuator)
        balance upright."""
        return self.setpoint.q1 if self.model.actuator is not None else None


class Setup(NamedTuple):
    """What an experiment simulates: the plant, the controller and the plant's set point."""

    plant: Plant
    controller: Controller
    x_eq: np.ndarray
    synthesis: dict | None


def setup(spec: RoaSpec, controller: Controller | None = None) -> Setup:
    """The simulated plant, the controller designed on the model, and the set point.

    Args:
        spec: the experiment.
        controller: a controller built elsewhere (e.g. a synthesis shared by many maps);
            default ``spec.controller.build(...)``.
    """
    plant = spec.plant.build(spec.model)
    x_eq, _ = make_plant(spec.model, spec.plant.fidelity).set_point(spec.q1)
    synthesis = None
    if controller is None:
        if isinstance(spec.controller, Hinf):
            design = design_hinf(spec.model, spec.controller)
            controller = hinf_controller(design, spec.model, spec.setpoint.q1_deg)
            synthesis = {"gamma": design.gamma, "gamma_opt": design.gamma_opt}
        else:
            controller = spec.controller.build(spec.model, spec.q1, spec.plant.fidelity)
    return Setup(plant, controller, np.asarray(x_eq), synthesis)


class Reference(NamedTuple):
    """What a sweep of the experiment measures against: the closed loop's rest point, whether
    the criteria use it, the early-retirement certificate and the criteria's ``q1*``."""

    rest: dict
    use_rest: bool
    certificate: object
    q1_star: float | None


def reference(spec: RoaSpec, s: Setup) -> Reference:
    """The rest point, the certificate (with ``sim.early_retirement``) and the criteria's ``q1*``.

    ``criteria.reference = "rest"`` measures against the closed loop's stable rest point, and
    against the set point when there is none (recorded as ``reference_used``); a neutral mode (the
    pneumatic plant's conserved air mass) counts as stable.
    """
    # both are deterministic in their inputs: a command with the result cache on loads them
    # when this code computed them before on this machine (drivers.memo)
    rest = memo.cached("rest_point", (s.plant, s.controller, s.x_eq),
                       lambda: rest_point(s.plant, s.controller, s.x_eq))
    use_rest = spec.criteria.reference == "rest" and rest["found"] and rest["max_real_eig"] < 1e-8
    xi_ref = np.asarray(rest["xi"]) if use_rest else None
    cert = None
    if spec.sim.early_retirement:
        dt, tol = spec.sim.dt, spec.criteria.tolerance_deg
        cert = memo.cached("certificate", (s.plant, s.controller, s.x_eq, dt, tol, xi_ref),
                           lambda: certify(s.plant, s.controller, s.x_eq, dt=dt, tolerance_deg=tol, xi_eq=xi_ref))
    return Reference(rest, use_rest, cert, None if xi_ref is None else float(xi_ref[0]))


def map_section(cert, x_eq, velocities) -> dict:
    """The certificate's proven set in a map's (q1, q2) plane (the map's velocities, the other
    states at the set point): ``(y - center)^T S (y - center) <= level`` in the angle offsets
    ``y`` (rad) from the set point; empty when ``level <= 0``."""
    x = np.array(x_eq, dtype=float)
    x[2:4] += np.asarray(velocities, dtype=float)
    center, S, level = proven_section(cert, x, [0, 1])
    return {"center_rad": center.tolist(), "S": S.tolist(), "level": level}


def proven_layers(spec: RoaSpec, s: Setup, ref: Reference, max_ratio: float, progress=None, certificate=None):
    """The loop's :func:`~jaxacrobot.roa.basin.prove_basin` beyond ``ref``'s certificate (or
    ``certificate``, e.g. a shaped V's; kept by :mod:`jaxacrobot.drivers.memo` like the
    certificate), or the certificate when the loop has too many states for the layers.
    ``progress(done, total)`` over the layers."""
    cert, crit, dt = ref.certificate if certificate is None else certificate, spec.criteria, spec.sim.dt
    q1 = ref.q1_star

    def compute():
        total = max(1, math.ceil(math.log(max_ratio) / math.log(DEFAULT_RATIO) - 1e-9))
        report = None if progress is None else (lambda ratio, layers, enclosures: progress(min(layers, total), total))
        return prove_basin(s.plant, s.controller, cert, dt=dt, horizon_s=crit.horizon_s, limit_deg=crit.limit_deg,
                           q1_star=q1, max_ratio=max_ratio, progress=report)

    out = memo.cached("basin", (s.plant, s.controller, cert.P, cert.xi_eq, cert.proven_level, dt, crit.horizon_s,
                                crit.limit_deg, q1, max_ratio), compute)
    return cert if out is None else out


def layers_document(b) -> dict:
    """The layered proof's levels, decreases and costs (``roa.json``'s ``certificate.layers``,
    ``volume.json``'s ``certified.layers``)."""
    return {"level": b.level, "inner_level": b.inner_level, "levels": list(b.levels), "decrease": list(b.decrease),
            "steps": b.steps, "horizon_steps": b.horizon_steps, "pieces": b.pieces, "enclosures": b.enclosures,
            "q1_extent_deg": math.degrees(b.q1_extent), "stopped": b.stopped, "elapsed_s": round(b.elapsed_s, 3)}


def model_document(p: AcrobotParams) -> dict:
    """The model's fields as written in result files (the actuator as a nested table)."""
    return dump(p)


def design_document(design) -> dict:
    """The design's config table (``kind`` first)."""
    return dump(design)


def run_roa(spec: RoaSpec, *, progress=None, controller: Controller | None = None,
            synthesis: dict | None = None, before_sweep=None, proof_progress=None) -> dict:
    """Run the experiment's sweep; returns the ``roa.json`` document.

    Args:
        spec: the experiment.
        progress: optional callable ``progress(done, total)`` (host side).
        controller: a controller built elsewhere (default: designed from ``spec.controller``).
        synthesis: with ``controller``, what its synthesis reported (e.g. gamma), for the document.
        before_sweep: optional callable (no arguments) called just before the sweep runs, when
            the host is about to wait on the devices (the CLI starts importing matplotlib there).
        proof_progress: optional ``progress(done, total)`` over the layers of ``proof.kind =
            "layers"``.
    """
    t0 = time.perf_counter()
    s = setup(spec, controller)
    synthesis = s.synthesis if controller is None else synthesis
    plant, ctrl, x_eq = s.plant, s.controller, s.x_eq
    grid = make_grid(x_eq, spec.grid)
    criteria = spec.criteria
    devices = spec.sim.devices or None
    delta = spec.sim.fragility_rad
    n = grid.x0.shape[0]
    # one sweep runs the nominal initial conditions and, with a fragility check, the perturbed
    # reruns beside them (a run's outcome does not depend on the runs beside it): one program
    x0 = np.concatenate([grid.x0, perturbed(grid.x0, delta)]) if delta > 0 else grid.x0
    # its program compiles in the background while the rest point and the certificate are
    # computed (it depends on shapes, not on their values)
    compile_ahead(plant, ctrl, x0, dt=spec.sim.dt, criteria=criteria, devices=devices, progress=progress is not None)
    ref = reference(spec, s)
    rest, use_rest, cert, q1_star = ref.rest, ref.use_rest, ref.certificate, ref.q1_star
    if before_sweep is not None:
        before_sweep()
    res = sweep(plant, ctrl, x0, dt=spec.sim.dt, criteria=criteria, certificate=cert, devices=devices,
                progress=progress, q1_star=q1_star)
    conv = res.converged[:n].reshape(grid.shape)
    frag = compare(res.converged[:n], res.converged[n:], delta, res.elapsed_s) if delta > 0 else None
    certificate = None
    if cert is not None:
        certificate = {"level": cert.level, "proven_level": cert.proven_level, "samples": cert.samples,
                       "section": map_section(cert, x_eq, spec.grid.velocities)}
        if spec.proof.kind == "layers":
            b = proven_layers(spec, s, ref, spec.proof.max_ratio, proof_progress)
            if b is not cert:  # None: the loop has too many states for the layers
                certificate["layers"] = {**layers_document(b), "proven_level": b.proven_level,
                                         "section": map_section(b, x_eq, spec.grid.velocities)}
            else:
                certificate["layers"] = None
    return {
        "name": spec.name,
        "q1_offsets_deg": grid.q1_offsets_deg.tolist(),
        "q2_offsets_deg": grid.q2_offsets_deg.tolist(),
        "converged": conv.astype(int).tolist(),
        "diverged": res.diverged[:n].reshape(grid.shape).astype(int).tolist(),
        "decided_s": np.round(res.decided_s[:n].reshape(grid.shape), 6).tolist(),
        "count": int(conv.sum()),
        "total": int(conv.size),
        "velocities_rad_s": list(spec.grid.velocities),
        "fragile": None if frag is None else frag.fragile.reshape(grid.shape).astype(int).tolist(),
        "fragile_count": None if frag is None else int(frag.fragile.sum()),
        "count_range": None if frag is None else list(count_range(res.converged[:n], frag.fragile)),
        "certified_early": int(res.certified[:n].sum()),
        "elapsed_s": round(time.perf_counter() - t0, 4),
        "sweep_s": round(res.elapsed_s, 4),
        "runs": int(x0.shape[0]),
        "devices": res.devices,
        "backend": jax.default_backend(),
        "model": model_document(spec.model),
        "plant": {**dump(spec.plant), "states": int(x_eq.shape[0]), "x_eq": np.asarray(x_eq).tolist()},
        "design": design_document(spec.controller),
        "controller": to_dict(ctrl),
        "synthesis": synthesis,
        "criteria": {**dump(criteria), "reference_used": "rest" if use_rest else "set_point"},
        "sim": {**dump(spec.sim), "integrator": "rk4", "dtype": "float64"},
        "certificate": certificate,
        "set_point_deg": [math.degrees(x_eq[0]), math.degrees(x_eq[1])],
        "closed_loop_equilibrium": {k: v for k, v in rest.items() if k != "xi"},
    }


def response_document(spec: RoaSpec, *, push_q1dot: float = 0.5, duration_s: float = 5.0,
                      controller: Controller | None = None) -> dict:
    """The experiment's closed loop after a push (Fig. 9-style), as ``response.json``.

    Returns:
        ``t`` (s), ``q1_deg``, ``q2_deg``, ``tau2_Nm`` (the torque acting at joint 2),
        ``tau_cmd_Nm`` (the controller's command), and what was run.
    """
    s = setup(spec, controller)
    r = push_response(s.plant, s.controller, s.x_eq, push_q1dot=push_q1dot, duration_s=duration_s, dt=spec.sim.dt)
    return {
        "name": spec.name,
        "push_q1dot_rad_s": push_q1dot,
        "dt": spec.sim.dt,
        "t": r.t.tolist(),
        "q1_deg": np.degrees(r.x[:, 0]).tolist(),
        "q2_deg": np.degrees(r.x[:, 1]).tolist(),
        "tau2_Nm": r.tau2.tolist(),
        "tau_cmd_Nm": r.tau_cmd.tolist(),
        "set_point_deg": [math.degrees(s.x_eq[0]), math.degrees(s.x_eq[1])],
        "fidelity": spec.plant.fidelity,
        "design": design_document(spec.controller),
        "controller": to_dict(s.controller),
        "stays_up": r.stays_up,
    }

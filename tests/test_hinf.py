"""Tests of the H-infinity pipeline: weights, uncertainty model, generalized plant, synthesis,
reduction.

References (independent of the code under test): ``scipy.signal.butter(..., analog=True)``
frequency responses; the paper's Sec. V equations evaluated directly at ``s = j w``;
python-control ``hinfsyn`` (SLICOT SB10AD, optimal gamma) and slycot ``sb10ad(job=4)``
(the Glover-Doyle central controller at a given gamma); closed-loop H-infinity norms from a
dense numpy frequency sweep and SLICOT AB13DD (``control.linfnorm``); central finite
differences; the balanced-truncation error bound, ``control.balred`` (SLICOT AB09MD) and
``control.hsvd``.

The paper's plant is the robot preset ``jaxacrobot.model.robot()`` linearized at 30..60 deg.
"""

import dataclasses
import math

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal as ss
import slycot

from jaxacrobot import model
from jaxacrobot.control.hinf import (
    BINDING,
    check_assumptions,
    frequency_response,
    hinf_norm,
    hinfsyn,
    lower_lft,
)
from jaxacrobot.control.reduce import reduce
from jaxacrobot.control.uncertain import (
    PLANT_INPUTS,
    PLANT_OUTPUTS,
    coverage,
    generalized_plant,
    generalized_plant_statespace,
    linearize_family,
    uncertain_linearization,
)
from jaxacrobot.control.weights import DEFAULT_ORDERS, Weights, butterworth
from hinf_suite import SUITE

pytestmark = pytest.mark.filterwarnings("ignore::FutureWarning")  # control.augw uses connect()

DEG = math.pi / 180


# ---------------------------------------------------------------------------------------
# Independent references (numpy)
# ---------------------------------------------------------------------------------------


def _freqresp(sys, w):
    """(k, p, m) complex frequency response by dense numpy solves."""
    A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in sys)
    n = A.shape[0]
    return np.stack([C @ np.linalg.solve(1j * wi * np.eye(n) - A, B) + D for wi in w])


def _sweep_norm(sys, w=None):
    """H-infinity norm by a dense log sweep refined around the peak (numpy, a lower bound
    within the grid's resolution)."""
    A = np.asarray(sys[0])
    if w is None:
        ev = np.abs(np.linalg.eigvals(A))
        w = np.concatenate([[0.0], np.logspace(-3, 4, 1500), ev])
    s = np.array([np.linalg.svd(G, compute_uv=False)[0] for G in _freqresp(sys, w)])
    k = int(np.argmax(s))
    lo, hi = w[max(k - 1, 0)], w[min(k + 1, len(w) - 1)]
    w2 = np.linspace(lo, hi, 400)
    s2 = max(np.linalg.svd(G, compute_uv=False)[0] for G in _freqresp(sys, w2))
    return max(s[k], s2)


def _ab13dd(sys):
    return control.linfnorm(control.ss(*(np.asarray(M) for M in sys)), tol=1e-10)[0]


def _max_re(A):
    return float(np.max(np.linalg.eigvals(np.asarray(A)).real))


def _sb10ad_at(P, nmeas, ncon, gamma):
    """SLICOT's central controller at a given gamma (job=4: no gamma iteration)."""
    A, B, C, D = (np.asarray(M, dtype=float) for M in P)
    out = slycot.sb10ad(A.shape[0], B.shape[1], C.shape[0], ncon, nmeas, gamma, A, B, C, D, job=4)
    return out[1:5]


# ---------------------------------------------------------------------------------------
# Fixtures: the paper's plant and its synthesis (compiled once for the module)
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def robot_params():
    return model.robot()


@pytest.fixture(scope="module")
def unc(robot_params):
    return uncertain_linearization(robot_params, 30 * DEG, 60 * DEG, 7)


@pytest.fixture(scope="module")
def paper(unc):
    # fh = 5 Hz, the gamma-scan setting of docs/hinf.md (the default is 2 Hz since the 10 Hz
    # force loop destabilizes fh = 5): its central controller is unstable, which exercises
    # reduce's stable/unstable split on the paper plant.
    P = generalized_plant(unc, Weights(fh=5.0))
    # margin 0.01 (the robot configs' setting and the former default): docs/hinf.md's
    # reduction table and closed-loop numbers were measured on this controller
    res = hinfsyn(P, 4, 1, margin=0.01)
    G = generalized_plant_statespace(unc, Weights(fh=5.0))
    _, _, gam_slycot, _ = control.hinfsyn(G, 4, 1)
    return P, res, gam_slycot


# ---------------------------------------------------------------------------------------
# Weights
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["low", "high"])
@pytest.mark.parametrize("order", [1, 2, 3, 4, 5])
def test_butterworth_matches_scipy(kind, order):
    fc, gain = 1.7, 2.5
    w = np.logspace(-2, 3, 120)
    H = _freqresp(butterworth(order, fc, kind, gain), w)[:, 0, 0]
    b, a = ss.butter(order, 2 * np.pi * fc, kind, analog=True)
    _, ref = ss.freqs(b, a, w)
    # absolute error relative to the passband gain (the stopband is many decades down)
    np.testing.assert_allclose(H, gain * ref, rtol=0, atol=1e-12 * gain)
    A, B, C, D = (np.asarray(M) for M in butterworth(order, fc, kind, gain))
    assert A.shape == (order, order)
    if kind == "high":  # the zeros are exactly at s = 0: A - B C / D is nilpotent
        Z = np.linalg.matrix_power(A - B @ C / D[0, 0], order)
        assert np.max(np.abs(Z)) <= 1e-12 * (2 * np.pi * fc) ** order


def test_butterworth_cutoff_gradient():
    """d |H(jw)|^2 / d fc against the closed form of the Butterworth magnitude."""
    w = jnp.array([3.0, 10.0, 40.0])
    n, fc = 3, 1.3

    def mag2(f, kind):
        re, im = frequency_response(butterworth(n, f, kind), w)
        return re[:, 0, 0] ** 2 + im[:, 0, 0] ** 2

    for kind in ("low", "high"):
        g = np.asarray(jax.jacfwd(mag2)(fc, kind))
        x = np.asarray(w) / (2 * np.pi * fc)
        # |H|^2 = 1 / (1 + x^(2n)) (low), x^(2n) / (1 + x^(2n)) (high); dx/dfc = -x / fc
        dlow = 2 * n * x ** (2 * n - 1) / (1 + x ** (2 * n)) ** 2 * (x / fc)
        np.testing.assert_allclose(g, dlow if kind == "low" else -dlow, rtol=1e-10)


def test_weights_validation_and_order():
    w = Weights()
    assert (w.order1, w.order2, w.order_h, w.order_n) == DEFAULT_ORDERS
    assert 4 + w.order == 19  # the paper's 19th-order controller (Sec. VII-B)
    with pytest.raises(ValueError, match="fc1"):
        Weights(fc1=-1.0)
    with pytest.raises(ValueError, match="order_n"):
        Weights(order_n=1.5)
    with pytest.raises(ValueError, match="kind"):
        butterworth(2, 1.0, "band")
    leaves, tree = jax.tree_util.tree_flatten(w)
    assert len(leaves) == 8 and jax.tree_util.tree_unflatten(tree, leaves).order == w.order


# ---------------------------------------------------------------------------------------
# Uncertainty model and generalized plant
# ---------------------------------------------------------------------------------------


def _family(p, q1, chunk=7):
    """linearize_family in chunks of the fixture's size (reuses its compiled program)."""
    q1 = np.asarray(q1, dtype=float)
    pad = np.concatenate([q1, np.full((-len(q1)) % chunk, q1[-1])])
    parts = [linearize_family(p, pad[i : i + chunk]) for i in range(0, len(pad), chunk)]
    A = np.concatenate([np.asarray(a) for a, _ in parts])[: len(q1)]
    B = np.concatenate([np.asarray(b) for _, b in parts])[: len(q1)]
    return A, B


def test_uncertainty_covers_dense_range(robot_params, unc):
    A, B = _family(robot_params, np.linspace(30, 60, 121) * DEG)
    cov = coverage(unc, A, B)
    assert bool(jnp.all(cov.covered)), "a linearization in 30..60 deg falls outside its intervals"
    # the two uncertainty channels (xi_i = delta_i zeta_i) represent the family to within a
    # few percent, with |delta_i| <= 1
    assert float(jnp.max(cov.channel_residual)) < 0.02
    assert float(jnp.max(jnp.abs(cov.channel_delta))) <= 1 + 1e-9
    # the kinematic rows carry no uncertainty; the fit is exact at the ends (monotone entries)
    assert float(jnp.max(jnp.abs(unc.A_half[:2]))) == 0.0
    d = np.asarray(cov.delta)[[0, -1]]
    np.testing.assert_allclose(np.nanmin(d[0]), -1.0, atol=1e-12)
    np.testing.assert_allclose(np.nanmax(d[1]), 1.0, atol=1e-12)
    # outside the fitted range the model does not cover
    A2, B2 = _family(robot_params, np.array([25.0, 65.0]) * DEG)
    assert not bool(jnp.any(coverage(unc, A2, B2).covered))


def test_generalized_plant_is_the_written_equations(unc):
    """P(jw) of the state-space plant against Sec. V's equations evaluated at s = jw, with the
    weights from scipy's Butterworth design (independent realization)."""
    wts = Weights(fc1=0.8, fc2=1.6, fh=6.0, fn=12.0, g1=1.5, g2=0.7, gh=2.0, gn=0.3)
    P = generalized_plant(unc, wts)
    assert P[0].shape == (19, 19) and P[3].shape == (len(PLANT_OUTPUTS), len(PLANT_INPUTS))
    A0, B0 = np.asarray(unc.A_mid), np.asarray(unc.B_mid)
    Nx, Nu = np.asarray(unc.A_half)[2:4], np.asarray(unc.B_half)[2:4]

    def W(order, fc, kind, g, s):
        b, a = ss.butter(order, 2 * np.pi * fc, kind, analog=True)
        return g * np.polyval(b, s) / np.polyval(a, s)

    w = np.array([0.0, 0.3, 2.0, 9.0, 50.0])
    H = _freqresp(P, w)
    for k, wk in enumerate(w):
        s = 1j * wk
        # inputs [xi1 xi2 db1 db2 n1..n4 dtau2]: xi -> rows 3, 4; db -> rows 1, 2; u -> B
        Bin = np.zeros((4, 9))
        Bin[2, 0] = Bin[3, 1] = 1.0
        Bin[0, 2] = Bin[1, 3] = 1.0
        Bin[:, 8] = B0[:, 0]
        X = np.linalg.solve(s * np.eye(4) - A0, Bin)
        ref = np.zeros((9, 9), dtype=complex)
        ref[0:2] = Nx @ X
        ref[0:2, 8] += Nu[:, 0]
        ref[2] = W(wts.order1, wts.fc1, "low", wts.g1, s) * X[0]
        ref[3] = W(wts.order2, wts.fc2, "low", wts.g2, s) * X[1]
        ref[4, 8] = W(wts.order_h, wts.fh, "high", wts.gh, s)
        ref[5:9] = X
        ref[5:9, 4:8] += W(wts.order_n, wts.fn, "high", wts.gn, s) * np.eye(4)
        np.testing.assert_allclose(H[k], ref, rtol=0, atol=1e-10 * np.max(np.abs(ref)))


def test_paper_plant_assumptions(paper):
    P, _, _ = paper
    check_assumptions(P, 4, 1)  # D12, D21 rank, j-omega-axis conditions, A1


# ---------------------------------------------------------------------------------------
# Synthesis on the paper's plant
# ---------------------------------------------------------------------------------------


def test_paper_gamma_matches_slycot(paper):
    P, res, gam_slycot = paper
    assert bool(res.ok)
    assert abs(float(res.gamma_opt) / gam_slycot - 1) < 1e-4  # brief: 1 %; observed ~1e-8
    np.testing.assert_allclose(float(res.gamma), 1.01 * float(res.gamma_opt), rtol=1e-12)  # margin=0.01
    assert res.controller[0].shape == (19, 19)


def test_paper_closed_loop_norm(paper):
    P, res, gam_slycot = paper
    cl = res.closed_loop
    assert _max_re(cl[0]) < 0
    sweep, ab13 = _sweep_norm(cl), _ab13dd(cl)
    gamma = float(res.gamma)
    assert ab13 <= gamma * (1 + 1e-6) and sweep <= gamma * (1 + 1e-6)
    # and the optimum cannot be beaten: the achieved norm is at least SLICOT's gamma_opt
    assert ab13 >= gam_slycot * (1 - 1e-6)
    np.testing.assert_allclose(hinf_norm(cl)[0], ab13, rtol=1e-6)
    np.testing.assert_allclose(sweep, ab13, rtol=1e-3)


def test_paper_controller_matches_sb10ad(paper):
    P, res, _ = paper
    Kref = _sb10ad_at(P, 4, 1, float(res.gamma))
    w = np.logspace(-2, 3, 60)
    H, Href = _freqresp(res.controller, w), _freqresp(Kref, w)
    np.testing.assert_allclose(H, Href, rtol=0, atol=1e-7 * np.max(np.abs(Href)))


def test_closed_loop_lft_matches_python_control(paper):
    P, res, _ = paper
    G = control.ss(*(np.asarray(M) for M in P))
    K = res.to_statespace()
    CL = G.lft(K, nu=1, ny=4)  # python-control's lower LFT, u = K y (Skogestad A.7)
    w = np.array([0.0, 0.5, 5.0, 50.0])
    np.testing.assert_allclose(
        _freqresp(res.closed_loop, w), _freqresp((CL.A, CL.B, CL.C, CL.D), w), atol=1e-9
    )
    lft2 = lower_lft(P, res.controller, 4, 1)
    np.testing.assert_allclose(np.asarray(lft2[0]), np.asarray(res.closed_loop[0]), atol=1e-12)


# ---------------------------------------------------------------------------------------
# Textbook plants
# ---------------------------------------------------------------------------------------


def _pc_test_plant():
    """python-control's hinfsyn test plant (robust_test.py; values from Octave / SB10AD)."""
    return control.ss(-1, [[1, 1]], [[1], [1]], [[0, 1], [1, 0]]), 1, 1


def _mixsyn_plant():
    """Mixed sensitivity (control.augw): biproper non-minimum-phase unstable G, so both
    D11 = W1(inf) and D22 = -G(inf) are nonzero."""
    s = control.tf("s")
    G = control.ss((s - 3) * (s + 5) / ((s - 1) * (s + 4)))
    W1 = control.ss((0.5 * s + 2) / (s + 0.02))
    W2 = control.ss(control.tf([0.1], [1]))
    return control.augw(G, W1, W2), 1, 1


def _dgkf_plant(seed):
    """Random DGKF-form plant, unstable A, all of D11, D12, D21, D22 nonzero and unscaled."""
    rng = np.random.default_rng(seed)
    n, m1, m2, p1, p2 = 5, 3, 2, 3, 2
    A = rng.normal(size=(n, n))
    B = rng.normal(size=(n, m1 + m2))
    C = rng.normal(size=(p1 + p2, n))
    D = rng.normal(size=(p1 + p2, m1 + m2))
    D[:p1, :m1] *= 0.3
    assert _max_re(A) > 0
    return control.ss(A, B, C, D), p2, m2


@pytest.mark.parametrize(
    "make", [_mixsyn_plant, lambda: _dgkf_plant(0), lambda: _dgkf_plant(1)], ids=["augw", "dgkf0", "dgkf1"]
)
def test_textbook_plants(make):
    G, nmeas, ncon = make()
    _, _, gam_slycot, _ = control.hinfsyn(G, nmeas, ncon)
    res = hinfsyn(G, nmeas, ncon)
    assert bool(res.ok)
    assert abs(float(res.gamma_opt) / gam_slycot - 1) < 1e-4  # brief: 1 %; observed ~1e-8
    cl = res.closed_loop
    assert _max_re(cl[0]) < 0
    norm = _sweep_norm(cl)
    assert norm <= float(res.gamma) * (1 + 1e-6)
    assert _ab13dd(cl) <= float(res.gamma) * (1 + 1e-6)
    Kref = _sb10ad_at((G.A, G.B, G.C, G.D), nmeas, ncon, float(res.gamma))
    w = np.logspace(-2, 3, 40)
    H, Href = _freqresp(res.controller, w), _freqresp(Kref, w)
    np.testing.assert_allclose(H, Href, rtol=0, atol=1e-7 * np.max(np.abs(Href)))


def test_python_control_test_plant():
    """Octave/SB10AD's published controller K = (-3, 1, -1, 0). Its optimal gamma is 0 (the
    closed loop can be made zero), so gamma_opt lands on the gamma_min floor."""
    G, nmeas, ncon = _pc_test_plant()
    res = hinfsyn(G, nmeas, ncon)
    assert bool(res.ok)
    np.testing.assert_allclose(float(res.gamma_opt), 1e-6, rtol=1e-6)
    Ak, Bk, Ck, Dk = (np.asarray(M) for M in res.controller)
    np.testing.assert_allclose([Ak[0, 0], Bk[0, 0], Ck[0, 0], Dk[0, 0]], [-3, 1, -1, 0], atol=1e-8)
    K = res.to_statespace()
    assert isinstance(K, control.StateSpace) and K.nstates == 1


# ---------------------------------------------------------------------------------------
# Gradients
# ---------------------------------------------------------------------------------------

_W = jnp.array([0.3, 3.0, 30.0])  # rad/s


def _scalar(res):
    """A smooth, realization-independent scalar: |K(jw)|^2 + |T_zw(jw)|_F^2 at three w."""
    re, im = frequency_response(res.controller, _W)
    re2, im2 = frequency_response(res.closed_loop, _W)
    return jnp.sum(re**2 + im**2) + jnp.sum(re2**2 + im2**2)


def test_gradients_match_finite_differences(robot_params):
    """d/d fc1 (weight cutoff) and d/d m2 (plant mass, through the equilibria, the
    linearizations, the midpoint/half-range fit and the plant) of a scalar of the synthesis.

    ``hinfsyn`` without ``gamma`` differentiates the whole pipeline: gamma_opt moves with
    the data (implicit derivative at its binding condition) and the controller is built at
    (1 + margin) gamma_opt. Checked three ways: reverse mode (``jax.grad``) against forward
    mode (``jax.jvp``) and against central differences of the whole pipeline; the
    held-level gradient (gamma fixed) against its own central differences; and the chain
    rule total = held + (1 + margin) dgamma_opt * d(scalar)/d(gamma).

    The central differences need gamma_opt far more accurate than the default rtol = 1e-7:
    the bisection's resolution (~2e-7 in gamma here) over a step of 2e-4 is an error of
    ~1e-3 in dgamma_opt, which d(scalar)/d(gamma) ~ -4e3 turns into ~15 % of the scalar's
    derivative (FD -96.8 against -82.7 at h = 1e-4). The search runs with rtol = 1e-12.
    """

    def pipeline(fc1, m2, gamma):
        p = dataclasses.replace(robot_params, m2=m2)
        unc = uncertain_linearization(p, 30 * DEG, 60 * DEG, 7)
        res = hinfsyn(generalized_plant(unc, Weights(fc1=fc1, fh=5.0)), 4, 1, gamma=gamma)
        return _scalar(res), res.ok

    def optimal(fc1, m2):  # gamma_opt found by the search, differentiated implicitly
        p = dataclasses.replace(robot_params, m2=m2)
        unc = uncertain_linearization(p, 30 * DEG, 60 * DEG, 7)
        res = hinfsyn(generalized_plant(unc, Weights(fc1=fc1, fh=5.0)), 4, 1, margin=0.01, rtol=1e-12)
        return _scalar(res), (res.ok, res.gamma_opt, res.binding, res.gamma)

    fc, m2 = 1.0, float(robot_params.m2)
    (g_fc, g_m2), (ok, _, binding, gamma0) = jax.grad(optimal, argnums=(0, 1), has_aux=True)(fc, m2)
    assert bool(ok)
    assert BINDING[int(binding)] == "coupling"
    # reverse mode equals forward mode (the custom_jvp's tangent is transposed for grad)
    _, (j_fc, _) = jax.jvp(lambda a: optimal(a, m2), (fc,), (1.0,))
    _, (j_m2, _) = jax.jvp(lambda b: optimal(fc, b), (m2,), (1.0,))
    np.testing.assert_allclose([float(g_fc), float(g_m2)], [float(j_fc), float(j_m2)], rtol=1e-10)
    f = lambda a, b: float(optimal(a, b)[0])
    h1, h2 = 1e-4, 1e-4
    fd_fc = (f(fc + h1, m2) - f(fc - h1, m2)) / (2 * h1)
    fd_m2 = (f(fc, m2 + h2) - f(fc, m2 - h2)) / (2 * h2)
    print(f"total: d/dfc1 grad {float(g_fc):.8g} FD {fd_fc:.8g}; d/dm2 grad {float(g_m2):.8g} FD {fd_m2:.8g}")
    # observed 5e-7 and 8e-7 (FD truncation and the 1e-12 search resolution)
    assert abs(float(g_fc) / fd_fc - 1) < 1e-5
    assert abs(float(g_m2) / fd_m2 - 1) < 1e-5
    # the held level: gamma fixed at the result's gamma
    (h_fc, h_m2), _ = jax.grad(pipeline, argnums=(0, 1), has_aux=True)(fc, m2, gamma0)
    fh = lambda a, b: float(pipeline(a, b, gamma0)[0])
    fdh_fc = (fh(fc + h1, m2) - fh(fc - h1, m2)) / (2 * h1)
    fdh_m2 = (fh(fc, m2 + h2) - fh(fc, m2 - h2)) / (2 * h2)
    assert abs(float(h_fc) / fdh_fc - 1) < 1e-4
    assert abs(float(h_m2) / fdh_m2 - 1) < 1e-4
    # chain rule: total = held + (1 + margin) dgamma_opt/dtheta * d(scalar)/d(gamma)
    (dg_fc, dg_m2) = jax.grad(lambda a, b: optimal(a, b)[1][1], argnums=(0, 1))(fc, m2)
    d_gamma, _ = jax.grad(lambda g: pipeline(fc, m2, g), has_aux=True)(gamma0)
    np.testing.assert_allclose(
        [float(g_fc), float(g_m2)],
        [float(h_fc) + 1.01 * float(dg_fc) * float(d_gamma), float(h_m2) + 1.01 * float(dg_m2) * float(d_gamma)],
        rtol=1e-8,
    )
    # traced data never raise: an infeasible gamma under grad gives ok=False (NaN results)
    _, bad = jax.grad(pipeline, argnums=(0, 1), has_aux=True)(fc, m2, 0.5 * gamma0)
    assert not bool(bad)


def test_gamma_opt_reverse_mode_branches():
    """Reverse mode of d gamma_opt (the transposed tangent of the custom_jvp). NaN on every
    plant entry where gamma_opt has no derivative (the binding code forced to "several" or
    "none"), never a silent zero. And the branches of conditions that do not bind cannot
    leak into the cotangent: on the paper plant the Y^-1 branch's Lyapunov operator (Y does
    not blow up there, so its Y^-1 is garbage) was singular and its zero cotangent came
    back as NaN (jax.grad NaN, jax.jvp finite). Reproduced here on a small plant by
    poisoning X^-1 and Y^-1 with 1e300: the coupling derivative stays finite and unchanged."""
    from jaxacrobot.control import hinf as H

    G, nmeas, ncon = SUITE["random_stable_2"]()
    P = tuple(jnp.asarray(np.asarray(M, dtype=float)) for M in (G.A, G.B, G.C, G.D))
    iters = max(1, math.ceil(math.log2(math.log(1e12) / math.log1p(1e-7))))
    search = H._gamma_search(*P, jnp.asarray(1e-6), jnp.asarray(1e6), nmeas=nmeas, ncon=ncon, iters=iters,
                             are_items=())
    assert BINDING[int(search.binding)] == "coupling"
    zeros = tuple(jnp.zeros_like(M) for M in P)

    def cotangent(s):
        _, vjp = jax.vjp(lambda dP: H._gamma_opt_tangent(P, dP, s, nmeas=nmeas, ncon=ncon), zeros)
        return vjp(jnp.ones(()))[0]

    for code in ("several", "none"):
        cts = cotangent(search._replace(binding=jnp.asarray(H._B[code], dtype=jnp.int32)))
        assert all(bool(jnp.all(jnp.isnan(c))) for c in cts), code
    clean = cotangent(search)
    poisoned = cotangent(search._replace(Z=jnp.full_like(search.Z, 1e300)))
    for a, b in zip(clean, poisoned):
        assert bool(jnp.all(jnp.isfinite(b)))
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


# ---------------------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------------------


def _ss(A, B1, B2, C1, C2, D11, D12, D21, D22):
    at = np.atleast_2d
    B = np.hstack([at(B1), at(B2)])
    C = np.vstack([at(C1), at(C2)])
    D = np.block([[at(D11), at(D12)], [at(D21), at(D22)]])
    return (at(A), B, C, D)


@pytest.mark.parametrize(
    "plant, match",
    [
        (_ss(-1, 1, 1, 1, 1, 0, 0, 1, 0), "D12 must have full column rank"),
        (_ss(-1, 1, 1, 1, 1, 0, 1, 0, 0), "D21 must have full row rank"),
        (_ss(1, 1, 0, 1, 1, 0, 1, 1, 0), r"\(A, B2\) is not stabilizable"),
        (_ss(1, 1, 1, 1, 0, 0, 1, 1, 0), r"\(C2, A\) is not detectable"),
        (_ss(0, 1, 1, 0, 1, 0, 1, 1, 0), "A3"),  # integrator invisible in z: zero at w = 0
        (_ss(0, 0, 1, 1, 1, 0, 1, 1, 0), "A4"),  # integrator not driven by w
    ],
)
def test_rank_conditions_raise(plant, match):
    with pytest.raises(ValueError, match=match):
        hinfsyn(plant, 1, 1)


def test_no_gamma_up_to_bound_raises(paper):
    P, res, _ = paper
    bound = 0.5 * float(res.gamma_opt)
    with pytest.raises(ValueError, match=f"gamma_max = {bound:g}"):
        hinfsyn(P, 4, 1, gamma_max=bound, gamma_min=bound * 1e-12)  # same bisection length
    with pytest.raises(ValueError, match="not achievable"):
        hinfsyn(P, 4, 1, gamma=bound)
    with pytest.raises(ValueError, match="ncon"):
        hinfsyn(P, 4, 9)


# ---------------------------------------------------------------------------------------
# Batching
# ---------------------------------------------------------------------------------------


def test_vmap_over_cutoffs_matches_eager(unc, paper):
    """jit(vmap(hinfsyn)) over cutoff settings equals one eager synthesis per setting (and the
    default setting equals SLICOT's gamma)."""
    _, res0, gam_slycot = paper
    fcs = jnp.array([0.5, 1.0, 2.0])

    def syn(fc):
        r = hinfsyn(generalized_plant(unc, Weights(fc1=fc, fc2=fc, fh=5.0)), 4, 1)
        return r.gamma_opt, r.ok, r.controller[3]

    g, ok, Dk = jax.jit(jax.vmap(syn))(fcs)
    assert bool(jnp.all(ok))
    for k, fc in enumerate(np.asarray(fcs)):
        r = hinfsyn(generalized_plant(unc, Weights(fc1=float(fc), fc2=float(fc), fh=5.0)), 4, 1)
        np.testing.assert_allclose(float(g[k]), float(r.gamma_opt), rtol=1e-10)
        np.testing.assert_allclose(np.asarray(Dk[k]), np.asarray(r.controller[3]), rtol=1e-6, atol=1e-9)
    assert abs(float(g[1]) / gam_slycot - 1) < 1e-4


# ---------------------------------------------------------------------------------------
# Reduction
# ---------------------------------------------------------------------------------------


def test_reduce_paper_controller(paper):
    P, res, _ = paper
    K = tuple(np.asarray(M) for M in res.controller)
    n_unst = int(np.sum(np.linalg.eigvals(K[0]).real > 0))
    red = reduce(K, 8)
    assert red.n_unstable == n_unst
    Kr = red.controller
    assert Kr[0].shape == (8, 8)
    # a-priori bound vs the measured ||K - Kr||_inf (dense sweep)
    w = np.concatenate([[0.0], np.logspace(-3, 4, 2000)])
    err = max(np.linalg.svd(d, compute_uv=False)[0] for d in _freqresp(K, w) - _freqresp(Kr, w))
    assert err <= float(red.bound) * (1 + 1e-8)
    assert err >= float(red.hsv[8 - n_unst]) * (1 - 1e-6)  # and at least the first discarded HSV
    # the unstable modes are kept exactly
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(np.asarray(Kr[0]))[np.linalg.eigvals(np.asarray(Kr[0])).real > 0]),
        np.sort_complex(np.linalg.eigvals(K[0])[np.linalg.eigvals(K[0]).real > 0]),
        rtol=1e-8,
    )
    # HSVs of the stable part against SLICOT AB09MD (its own stable/unstable split, Hammarling)
    nk = K[0].shape[0]
    out = slycot.ab09md("C", "B", "N", nk, 4, 1, K[0].copy(), K[1].copy(), K[2].copy(), alpha=0.0, nr=8)
    ns, hsv_ref = out[4], out[5]
    assert ns == nk - n_unst
    big = hsv_ref[:ns] > 1e-6 * hsv_ref[0]  # smaller ones carry Gramian rounding (and noise of non-minimal states)
    # the Gramians' rounding is absolute, ~ eps cond * hsv[0]: the smallest kept HSV (5e-6 hsv[0])
    # moved by 6e-12 hsv[0] (1.2e-6 relative) when the model's arithmetic changed at the ulp level
    np.testing.assert_allclose(np.asarray(red.hsv)[big], hsv_ref[:ns][big], rtol=1e-6, atol=1e-10 * hsv_ref[0])
    # python-control's balred (SLICOT AB09MD, unstable part kept) gives the same system
    Kb = control.balred(control.ss(*K), 8)
    np.testing.assert_allclose(
        _freqresp(Kr, w[::50]), _freqresp((Kb.A, Kb.B, Kb.C, Kb.D), w[::50]), atol=1e-8 * np.max(np.abs(_freqresp(K, w[::50])))
    )
    # the closed loop with the reduced controller: stable, norm close to the full one
    cl = lower_lft(P, Kr, 4, 1)
    assert _max_re(cl[0]) < 0
    norm_r = _ab13dd(cl)
    print(f"closed loop: full gamma {float(res.gamma):.4f}, 8-state reduced norm {norm_r:.4f}")
    assert norm_r < 1.1 * float(res.gamma)


def test_reduce_stable_system_and_errors():
    rng = np.random.default_rng(3)
    n = 8
    A = rng.normal(size=(n, n))
    A -= (np.max(np.linalg.eigvals(A).real) + 0.5) * np.eye(n)
    sys = (A, rng.normal(size=(n, 2)), rng.normal(size=(2, n)), rng.normal(size=(2, 2)))
    red = reduce(sys, 4)
    assert red.n_unstable == 0
    hsv_ref = slycot.ab09ad("C", "B", "N", n, 2, 2, sys[0].copy(), sys[1].copy(), sys[2].copy(), nr=4)[4]
    np.testing.assert_allclose(np.asarray(red.hsv), hsv_ref, rtol=1e-7)  # control.hsvd: ~1e-4 only
    diff = _freqresp(sys, np.logspace(-3, 3, 1500)) - _freqresp(red.controller, np.logspace(-3, 3, 1500))
    err = max(np.linalg.svd(d, compute_uv=False)[0] for d in diff)
    assert err <= float(red.bound) * (1 + 1e-8)
    with pytest.raises(ValueError, match="imaginary axis"):
        reduce((np.array([[0.0, 1.0], [-1.0, 0.0]]), np.ones((2, 1)), np.ones((1, 2)), np.zeros((1, 1))), 1)
    with pytest.raises(ValueError, match="unstable modes"):
        reduce((np.diag([1.0, 2.0, -1.0]), np.ones((3, 1)), np.ones((1, 3)), np.zeros((1, 1))), 1)


def test_hinf_norm_matches_ab13dd():
    rng = np.random.default_rng(5)
    for _ in range(3):
        n = 6
        A = rng.normal(size=(n, n))
        A -= (np.max(np.linalg.eigvals(A).real) + 0.1) * np.eye(n)
        sys = (A, rng.normal(size=(n, 2)), rng.normal(size=(3, n)), rng.normal(size=(3, 2)))
        np.testing.assert_allclose(hinf_norm(sys)[0], _ab13dd(sys), rtol=1e-7)
    assert hinf_norm((np.eye(1), np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 1))))[0] == math.inf


# ---------------------------------------------------------------------------------------
# The suite against SB10AD (tests/hinf_suite.py)
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(SUITE))
def test_suite_against_sb10ad(name):
    """Every suite plant: a controller (no failure), its closed-loop norm (measured
    independently) never above the returned gamma and within 0.1 % of SB10AD's. Where
    SB10AD's own closed loop is unstable (it returns such loops on a few plants) its gamma is
    the reference."""
    G, nmeas, ncon = SUITE[name]()
    _, cl_sb, gam_sb, _ = control.hinfsyn(G, nmeas, ncon)
    norm_sb, _ = hinf_norm(cl_sb)
    ref = norm_sb if math.isfinite(norm_sb) else gam_sb
    res = hinfsyn(G, nmeas, ncon)
    assert bool(res.ok)
    assert BINDING[int(res.binding)] not in ("none",)
    norm, _ = hinf_norm(res.closed_loop)
    assert _max_re(res.closed_loop[0]) < 0
    assert norm <= float(res.gamma) * (1 + 1e-8)
    assert norm <= 1.001 * ref + 1e-12, (norm, ref)
    assert abs(float(res.gamma_opt) - gam_sb) <= 1e-3 * gam_sb + 1e-5


def test_infeasible_level_names_the_condition():
    """Below gamma_opt the error names the failing condition and by how much."""
    G, nmeas, ncon = SUITE["stiff_7dec"]()
    res = hinfsyn(G, nmeas, ncon)
    with pytest.raises(ValueError, match="not achievable .*(coupling|X_inf|Y_inf)"):
        hinfsyn(G, nmeas, ncon, gamma=0.9 * float(res.gamma_opt))
    c = hinfsyn(G, nmeas, ncon, gamma=1.1 * float(res.gamma_opt)).conditions
    assert bool(c.feasible) and c.failures() == []


# ---------------------------------------------------------------------------------------
# The total derivative of gamma_opt
# ---------------------------------------------------------------------------------------

DERIVATIVE_PLANTS = ["sb10ad_doc", "augw", "random_unstable_1", "random_stable_2", "stiff_5dec", "damped_1e-2"]


def _direction(P, seed):
    """A random direction in the plant's (A, B, C, D), scaled to each matrix."""
    rng = np.random.default_rng(seed)
    return tuple(rng.normal(size=M.shape) * (np.max(np.abs(M)) + 1e-3) for M in P)


@pytest.mark.parametrize("name", DERIVATIVE_PLANTS)
def test_gamma_opt_total_derivative(name):
    """d gamma_opt and d(closed-loop scalar) along a random plant direction, against central
    differences of the whole pipeline (plant -> gamma_opt -> controller -> closed loop)."""
    G, nmeas, ncon = SUITE[name]()
    P = tuple(np.asarray(M, dtype=float) for M in (G.A, G.B, G.C, G.D))
    dP = _direction(P, 7)

    def run(t):
        Pt = tuple(M + t * dM for M, dM in zip(P, dP))
        r = hinfsyn(Pt, nmeas, ncon, rtol=1e-12, check=False)
        return r.gamma_opt, _scalar(r), r.binding

    (g0, s0, b0), (dg, ds, _) = jax.jvp(run, (0.0,), (1.0,))
    assert BINDING[int(b0)] != "several"
    h = 1e-6
    gp, sp, _ = run(h)
    gm, sm, _ = run(-h)
    fd_g = (float(gp) - float(gm)) / (2 * h)
    fd_s = (float(sp) - float(sm)) / (2 * h)
    print(name, BINDING[int(b0)], float(dg), fd_g, float(ds), fd_s)
    assert abs(float(dg) - fd_g) <= 1e-4 * abs(fd_g), (float(dg), fd_g)
    assert abs(float(ds) - fd_s) <= 1e-4 * abs(fd_s), (float(ds), fd_s)
    # against SB10AD-based finite differences of gamma_opt (its bisection tolerance limits these)
    if name in ("sb10ad_doc", "random_stable_2"):
        hs = 1e-3
        gam = lambda t: control.hinfsyn(control.ss(*(M + t * dM for M, dM in zip(P, dP))), nmeas, ncon)[2]
        fd_sb = (gam(hs) - gam(-hs)) / (2 * hs)
        assert abs(float(dg) - fd_sb) <= 1e-2 * abs(fd_sb), (float(dg), fd_sb)


def test_gamma_opt_gradient_under_vmap(unc):
    """vmap of grad(gamma_opt) over cutoff settings equals the per-setting gradients."""
    fcs = jnp.array([0.5, 1.0, 2.0])
    g = lambda fc: hinfsyn(generalized_plant(unc, Weights(fc1=fc, fh=5.0)), 4, 1).gamma_opt
    batched = jax.jit(jax.vmap(jax.grad(g)))(fcs)
    assert bool(jnp.all(jnp.isfinite(batched)))
    one = jax.jit(jax.grad(g))
    for k in range(3):
        np.testing.assert_allclose(float(batched[k]), float(one(fcs[k])), rtol=1e-8)

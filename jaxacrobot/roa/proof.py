"""A proof that a Lyapunov sublevel set is invariant under the sweep's floating-point step.

The sweep advances the closed loop with :func:`jaxacrobot.roa.sweep.step_batch`, one
RK4 step of ``xi' = F(xi)`` in float64 (docs/certificate.md states the argument and
its assumptions). This module encloses that floating-point step map ``S`` over a whole
ellipsoid by evaluating its jaxpr in *Taylor-model* arithmetic of order 3 (order 2
above :data:`THIRD_ORDER_MAX_STATES` states): with ``xi = xi_eq + T y`` and
``|y|_2 <= rho``, every intermediate quantity ``v`` of the step, as the compiled program
computes it in floating point, satisfies

    v(y) in c + g . y + y^T H y / 2 + C[y, y, y] / 6 + e . eps + [lo, hi]   for every |y| <= rho,

with ``c``, ``g``, ``H``, ``C`` floats (the value and derivatives of the step's arithmetic
at ``xi_eq``, up to bounded coefficient rounding), ``eps`` *noise symbols* (unknown
functions of ``y`` with ``|eps_k| <= 1``, shared by every quantity so that linear
combinations keep their correlations) carrying the terms beyond the kept order, and
``[lo, hi]`` an interval for the rounding. Each primitive maps Taylor models to a Taylor
model: sums, scaled sums and gain matrices coefficientwise; products keep the products
of the kept parts up to the kept order and bound the rest; smooth functions by their
Taylor expansion with an interval Lagrange remainder; ``max``/``min`` by a linear
relaxation. Each primitive's interval also absorbs the floating-point rounding of the
operation the compiled program performs (an allowance per operation, :class:`Rounding`),
and the sweep's polynomial :func:`jaxacrobot.model.trig.sincos` is enclosed as the true
sine and cosine plus its error bound.

At the output ``S(xi_eq + T y) - xi_eq = A y + q(y) / 2 + t(y) / 6 + E eps + b`` with a
small box ``b``. :func:`prove_level` turns this into the invariance of
``E_c = {(xi - xi_eq)^T P (xi - xi_eq) <= c}`` with the exact quadratic identity
``V(S) = V(d) - y^T H_d y + 2 (A y)^T P z + V(z)`` (``H_d`` the linear part's decrease
form, ``z`` the rest), see :class:`LevelProof`.
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend.core import Literal as _Literal

from jaxacrobot.model import trig
from jaxacrobot.roa import interval as iv
from jaxacrobot.roa.interval import ETA, U, Iv
from jaxacrobot.roa.sweep import step_batch

__all__ = ["Rounding", "Unsupported", "StepProgram", "Enclosure", "Frame", "LevelProof", "step_program", "enclose_steps",
           "enclose_step", "ellipsoid_frame", "decrease_bound", "prove_level"]


class Unsupported(Exception):
    """The step's jaxpr uses something the Taylor-model interpreter cannot bound (no proof)."""


class Rounding(NamedTuple):
    """Allowances for the floating-point rounding of each operation of the compiled step.

    Attributes:
        arith: ``add``/``sub``: ``arith * u * (|a| + |b|)``; ``mul``/``div`` (and each
            multiply of ``integer_pow``): ``arith * u * |result|`` (u = 2^-53). IEEE
            round-to-nearest needs 1; 2 also covers a compiler's contraction into fused
            multiply-adds, reassociation of three-term sums and division by a constant
            rewritten as a multiply by its rounded reciprocal.
        libm: ulps (of the result's magnitude) for the compiled program's ``sin``,
            ``cos``, ``sqrt``, ``exp``, ``log``, ``atan2``.
        sincos: ulps for :func:`jaxacrobot.model.trig.sincos` (its documented bound is
            2.5 for ``|x| <= trig.ACCURATE_BELOW``).
        sincos_limit: largest ``|x|`` the sincos bound covers (rad).
    """

    arith: float = 2.0
    libm: float = 2.0
    sincos: float = 3.0
    sincos_limit: float = trig.ACCURATE_BELOW


class TM:
    """``c + a . (y, eps) + y^T h y / 2 + t[y, y, y] / 6 + [lo, hi]`` for every ``|y|_2 <= rho``.

    ``a``'s first ``m`` columns multiply the ellipsoid coordinates ``y``, the rest the
    noise symbols (missing trailing columns are zero). Shapes: ``c``, ``lo``, ``hi``
    ``S``; ``a`` ``S + (width,)``; ``h`` ``S + (m, m)`` and ``t`` ``S + (m, m, m)``
    (symmetric). ``None`` stands for an exactly zero part (``lo is None``: no
    remainder interval). A second-order pass keeps ``t`` None.
    """

    __slots__ = ("c", "a", "h", "t", "lo", "hi", "bounds")

    def __init__(self, c, a=None, h=None, lo=None, hi=None, t=None):
        self.c = c = np.asarray(c, dtype=np.float64)
        if a is not None and a.shape[:-1] != c.shape:
            a = np.broadcast_to(a, c.shape + a.shape[-1:])
        if h is not None and h.shape[:-2] != c.shape:
            h = np.broadcast_to(h, c.shape + h.shape[-2:])
        if t is not None and t.shape[:-3] != c.shape:
            t = np.broadcast_to(t, c.shape + t.shape[-3:])
        if lo is not None and np.shape(lo) != c.shape:
            lo, hi = np.broadcast_to(lo, c.shape), np.broadcast_to(hi, c.shape)
        self.a, self.h, self.t, self.lo, self.hi = a, h, t, lo, hi
        self.bounds = None  # (linear, noise, quadratic, cubic, spread) over the pass's ball

    @property
    def constant(self) -> bool:
        """No dependence on ``y`` (it may still carry a rounding interval)."""
        return self.a is None and self.h is None and self.t is None

    @property
    def exact_constant(self) -> bool:
        """No dependence on ``y`` and no rounding interval: an exact float."""
        return self.constant and self.lo is None

    @property
    def shape(self):
        return self.c.shape


def _sum(*parts):
    """Sum of the non-None arrays (broadcast), or None."""
    out = None
    for p in parts:
        if p is not None:
            out = p if out is None else out + p
    return out


def _abs(x):
    return None if x is None else np.abs(x)


def _sym3(g, H):
    """``g_a H_bc + g_b H_ac + g_c H_ab``: ``(g . y)(y^T H y / 2) = that[y, y, y] / 6``."""
    gH = g[..., :, None, None] * H[..., None, :, :]
    return gH + np.swapaxes(gH, -3, -2) + np.swapaxes(gH, -3, -1)


def _ggg(g):
    return g[..., :, None, None] * g[..., None, :, None] * g[..., None, None, :]


class _Ctx:
    """One interpreter pass: the ball radius, the dimension, the order, the noise symbols and the allowances."""

    def __init__(self, m: int, rho: float, rounding: Rounding, order: int = 2, lanes: int = 1):
        self.m, self.rho, self.rnd, self.order = m, float(rho), rounding, order
        self.lanes = lanes  # independent sets evaluated side by side (enclose_steps)
        self.rho2 = float(iv.up(self.rho * self.rho))
        self.rho3 = float(iv.up(self.rho2 * self.rho))
        self.k = 0  # noise symbols so far
        self.where = None  # the equation being evaluated (diagnostics)
        self.sources: list = []  # per noise symbol: the equation that made it
        self.cache = None  # results of equations of constants, shared by the passes of a program
        self.path = ()  # the call sites of the sub-jaxpr being evaluated

    # -- coefficient arrays ---------------------------------------------------------------

    def pad(self, a, width=None):
        width = self.m + self.k if width is None else width
        if a is None or a.shape[-1] == width:
            return a
        return np.concatenate([a, np.zeros(a.shape[:-1] + (width - a.shape[-1],))], axis=-1)

    def aadd(self, *arrs):
        arrs = [a for a in arrs if a is not None]
        if not arrs:
            return None
        w = max(a.shape[-1] for a in arrs)
        return _sum(*[self.pad(a, w) for a in arrs])

    # -- bounds over the ball (upper bounds, shape S) ---------------------------------------

    def _bounds(self, t: TM):
        """``(max |g.y|, max |e.eps|, max |y^T h y| / 2, max |t[y,y,y]| / 6, their sum)``, upper
        bounds over the ball (Frobenius norms for the forms), computed once per quantity."""
        if t.bounds is None:
            z = np.zeros(t.shape)
            lin = noise = quad = cub = z
            m = self.m
            if t.a is not None:
                lin = iv.up(self.rho * iv.norm_up(t.a[..., :m]))
                if t.a.shape[-1] > m:
                    noise = iv.sum_up(np.abs(t.a[..., m:]))
            if t.h is not None:
                quad = iv.up(0.5 * iv.up(self.rho2 * self._fro(t.h, 2)))
            if t.t is not None:
                cub = iv.up(iv.up(self.rho3 * self._fro(t.t, 3)) / 6.0)
            spread = iv.up(iv.up(iv.up(lin + noise) + quad) + cub) if (t.a is not None or t.h is not None
                                                                       or t.t is not None) else z
            t.bounds = (lin, noise, quad, cub, spread)
        return t.bounds

    def lin_y(self, t: TM):
        """``max |g . y|``."""
        return self._bounds(t)[0]

    def noise(self, t: TM):
        """``max |e . eps|``."""
        return self._bounds(t)[1]

    @staticmethod
    def _fro(arr, axes):
        return iv.norm_up(arr.reshape(arr.shape[:arr.ndim - axes] + (-1,)))

    def quad(self, t: TM):
        """``max |y^T h y| / 2``."""
        return self._bounds(t)[2]

    def cub(self, t: TM):
        """``max |t[y, y, y]| / 6``."""
        return self._bounds(t)[3]

    def coef_err(self, ea=None, eh=None, et=None):
        """Bound on the effect of coefficient errors ``|da| <= ea``, ``|dh| <= eh``, ``|dt| <= et``."""
        out = 0.0
        if ea is not None:
            out = iv.up(out + iv.up(self.rho * iv.norm_up(ea[..., :self.m])))
            if ea.shape[-1] > self.m:
                out = iv.up(out + iv.sum_up(ea[..., self.m:]))
        if eh is not None:
            out = iv.up(out + iv.up(0.5 * iv.up(self.rho2 * self._fro(eh, 2))))
        if et is not None:
            out = iv.up(out + iv.up(iv.up(self.rho3 * self._fro(et, 3)) / 6.0))
        return out

    @staticmethod
    def rem(t: TM) -> Iv:
        if t.lo is None:
            z = np.zeros(t.shape)
            return Iv(z, z)
        return Iv(t.lo, t.hi)

    def spread(self, t: TM):
        """``max |v - c - r|``: the polynomial and noise parts together."""
        return self._bounds(t)[4]

    def rng(self, t: TM) -> Iv:
        """Enclosure of every value the quantity takes over the ball."""
        if t.exact_constant:
            return Iv(t.c, t.c)
        s = self.spread(t)
        r = self.rem(t)
        return Iv(iv.down(iv.down(t.c - s) + r.lo), iv.up(iv.up(t.c + s) + r.hi))

    def poly_range(self, t: TM) -> Iv:
        s = self.spread(t)
        return Iv(iv.down(t.c - s), iv.up(t.c + s))

    def mag(self, t: TM):
        return iv.mag(self.rng(t))

    def make(self, c, a, h, r: Iv, widen, nonlinear=None, t=None) -> TM:
        """A Taylor model with remainder ``r + [-widen, widen]``; a ``nonlinear`` magnitude
        (array ``>= 0``) becomes new noise symbols, one per element."""
        c = np.asarray(c, dtype=np.float64)
        if nonlinear is not None:
            rad = np.broadcast_to(np.asarray(nonlinear, dtype=np.float64), c.shape)
            if np.any(rad > 0):
                cols = self._symbols(rad)
                size = cols.shape[-1]
                a = self.pad(a if a is not None else np.zeros(c.shape + (self.m,)))
                a = np.concatenate([np.broadcast_to(a, c.shape + a.shape[-1:]), cols], axis=-1)
                self.k += size
                self.sources.extend([self.where] * size)
        r = iv.widen(r, widen)
        return TM(c, a, h, r.lo, r.hi, t)

    def _symbols(self, rad):
        """The coefficient columns of new noise symbols of magnitudes ``rad``: one per element.

        Lanes (:func:`enclose_steps`) share them: no operation mixes lanes, so within each
        lane the columns are that lane's own symbols, and one column serves the same
        element of every lane (identified by the one axis of the lanes' size; with none or
        several, one symbol per element of every lane).
        """
        shape = rad.shape
        axes = [i for i, s in enumerate(shape) if s == self.lanes] if self.lanes > 1 else []
        if len(axes) != 1:
            size = int(np.prod(shape)) if shape else 1
            cols = np.zeros((size, size))
            cols[np.arange(size), np.arange(size)] = np.reshape(rad, -1)
            return cols.reshape(shape + (size,))
        r = np.moveaxis(rad, axes[0], 0)
        rest = r.shape[1:]
        size = int(np.prod(rest)) if rest else 1
        cols = np.zeros((self.lanes, size, size))
        cols[:, np.arange(size), np.arange(size)] = r.reshape(self.lanes, size)
        return np.moveaxis(cols.reshape((self.lanes,) + rest + (size,)), 0, axes[0])

    # -- arithmetic ---------------------------------------------------------------------

    def add(self, x: TM, y: TM, executed: bool = True) -> TM:
        c = x.c + y.c
        a = self.aadd(x.a, y.a)
        h = _sum(x.h, y.h)
        t = _sum(x.t, y.t)
        # coefficient rounding: each coefficient one addition, |error| <= u |sum| <= u (|x_i| + |y_i|),
        # whose effect over the ball is at most u (S_x + S_y) (the parts' bounds)
        w = iv.up(2.0 * U * np.abs(c))
        if not (x.constant or y.constant):
            w = iv.up(w + iv.up(2.0 * U * iv.up(self.spread(x) + self.spread(y))))
        r = iv.add(self.rem(x), self.rem(y))
        if executed:
            w = iv.up(w + iv.up(self.rnd.arith * U * iv.up(self.mag(x) + self.mag(y))))
        return self.make(c, a, h, r, w, t=t)

    def neg(self, x: TM) -> TM:
        def n(v):
            return None if v is None else -v

        return TM(-x.c, n(x.a), n(x.h), n(x.hi), n(x.lo), n(x.t))

    def sub(self, x: TM, y: TM, executed: bool = True) -> TM:
        return self.add(x, self.neg(y), executed)

    def mul(self, x: TM, y: TM, executed: bool = True) -> TM:
        m = self.m
        c = x.c * y.c
        cx, cy = x.c[..., None], y.c[..., None]
        ta = [None if y.a is None else cx * y.a, None if x.a is None else cy * x.a]
        a = self.aadd(*ta)
        cx2, cy2 = cx[..., None], cy[..., None]
        th = [None if y.h is None else cx2 * y.h, None if x.h is None else cy2 * x.h]
        gx = None if x.a is None else x.a[..., :m]
        gy = None if y.a is None else y.a[..., :m]
        gg = None
        if gx is not None and gy is not None and self.order >= 2:
            outer = gx[..., :, None] * gy[..., None, :]
            gg = outer + np.swapaxes(outer, -1, -2)  # (gx.y)(gy.y) = y^T gg y / 2
        h = _sum(th[0], th[1], gg)
        tt = []
        if self.order >= 3:
            cx3, cy3 = cx2[..., None], cy2[..., None]
            tt = [None if y.t is None else cx3 * y.t, None if x.t is None else cy3 * x.t,
                  None if (gx is None or y.h is None) else _sym3(gx, y.h),
                  None if (gy is None or x.h is None) else _sym3(gy, x.h)]
        t = _sum(*tt)
        # beyond the kept orders: S_x S_y minus the kept products (L L; and L Q, Q L at third order)
        sx, sy = self.spread(x), self.spread(y)
        nonlinear = None
        if not (x.constant or y.constant):
            lx, ly = self.lin_y(x), self.lin_y(y)
            kept = iv.down(lx * ly)
            if self.order >= 3:
                kept = iv.down(kept + iv.down(iv.down(lx * self.quad(y)) + iv.down(self.quad(x) * ly)))
            nonlinear = np.maximum(iv.up(iv.up(sx * sy) - kept), 0.0)
        # |c_x| S_y + |c_y| S_x + S_x S_y bounds the kept product terms (with absolute values
        # inside) over the ball; each coefficient is rounded at most 7 times, so its rounding
        # moves the value by at most gamma_7 of that
        acx, acy = np.abs(x.c), np.abs(y.c)
        poly = iv.up(iv.up(iv.up(acx * sy) + iv.up(acy * sx)) + iv.up(sx * sy))
        w = iv.up(iv.up(2.0 * U * np.abs(c) + ETA) + iv.up(8.0 * U * poly + 8 * ETA))
        rx, ry = self.rem(x), self.rem(y)
        r = Iv(np.zeros(c.shape), np.zeros(c.shape))
        if y.lo is not None:
            r = iv.add(r, iv.mul(self.poly_range(x), ry))
        if x.lo is not None:
            r = iv.add(r, iv.mul(self.poly_range(y), rx))
        if x.lo is not None and y.lo is not None:
            r = iv.add(r, iv.mul(rx, ry))
        if executed:
            mz = iv.up(iv.up(iv.up(np.abs(c) + poly) + iv.mag(r)) + w)
            w = iv.up(w + iv.up(self.rnd.arith * U * mz + ETA))
        return self.make(c, a, h, r, w, nonlinear, t)

    def scale(self, x: TM, k) -> TM:
        """``k * x`` for a float array ``k``, real arithmetic (no executed rounding)."""
        return self.mul(TM(k), x, executed=False)

    def smooth(self, x: TM, f, ulps: float) -> TM:
        """``f(x)`` for a smooth f (an :class:`_Fn`: the value and three derivatives at points,
        the next derivatives over intervals); ``ulps``: the executed operation's allowance."""
        m = self.m
        # the Lagrange remainder's point lies between the centre and the value
        X = iv.hull(self.rng(x), iv.point(x.c))
        if not np.all(np.isfinite(X.lo) & np.isfinite(X.hi)):
            raise Unsupported("non-finite range")
        F0, D1, D2, D3 = f(x.c)
        c = 0.5 * F0.lo + 0.5 * F0.hi
        r = iv.sub(F0, iv.point(c))
        a = h = t = None
        w = np.zeros(c.shape)
        nonlinear = None
        if not x.exact_constant:
            d1, d2, d3 = _mid(D1), _mid(D2), _mid(D3)
            d1r, d2r, d3r = _radius(D1, d1), _radius(D2, d2), _radius(D3, d3)
            lx = self.lin_y(x)
            sx = self.spread(x)
            rem_mag = iv.mag(self.rem(x))
            wmax = iv.up(sx + rem_mag)
            gx = None if x.a is None else x.a[..., :m]
            terms_h, terms_t = [], []
            if x.a is not None:
                a = d1[..., None] * x.a
                if self.order >= 2:
                    terms_h.append(d2[..., None, None] * (gx[..., :, None] * gx[..., None, :]))
            if x.h is not None:
                terms_h.append(d1[..., None, None] * x.h)
            if self.order >= 3:
                if x.t is not None:
                    terms_t.append(d1[..., None, None, None] * x.t)
                if gx is not None and x.h is not None:
                    terms_t.append(d2[..., None, None, None] * _sym3(gx, x.h))
                if gx is not None:
                    terms_t.append(d3[..., None, None, None] * _ggg(gx))
            h, t = _sum(*terms_h), _sum(*terms_t)
            # |D1| S + |D2| wmax^2 / 2 + |D3| wmax^3 / 6 bounds the kept Taylor terms (absolute
            # values inside); each coefficient is rounded at most 7 times
            w2 = iv.up(wmax * wmax)
            w3 = iv.up(w2 * wmax)
            taylor = iv.up(iv.up(iv.up(iv.mag(D1) * sx) + iv.up(0.5 * iv.up(iv.mag(D2) * w2)))
                           + iv.up(iv.up(iv.mag(D3) * w3) / 6.0))
            # the derivatives' own rounding (the coefficients use their midpoints)
            w = iv.up(iv.up(iv.up(d1r * sx) + iv.up(0.5 * iv.up(d2r * w2))) + iv.up(8.0 * U * taylor + 8 * ETA))
            if x.lo is not None:
                r = iv.add(r, iv.mul(D1, self.rem(x)))
            # what the kept orders leave: R = w - g.y (all but the linear part, remainder included)
            R = np.maximum(iv.up(iv.up(sx - iv.down(lx)) + rem_mag), 0.0)
            if self.order >= 3:
                w = iv.up(w + iv.up(iv.up(d3r * w3) / 6.0))
                Rc = np.maximum(iv.up(R - iv.down(self.quad(x))), 0.0)  # R without the quadratic part
                # f''/2 (w^2 - L^2 - 2 L Q) + f'''/6 (w^3 - L^3) + f''''(xi)/24 w^4
                second = iv.up(0.5 * iv.up(iv.mag(D2) * iv.up(iv.up(2.0 * iv.up(lx * Rc)) + iv.up(R * R))))
                cubes = iv.up(iv.up(3.0 * iv.up(iv.up(lx * lx) * R))
                              + iv.up(iv.up(3.0 * iv.up(lx * iv.up(R * R))) + iv.up(R * iv.up(R * R))))
                third = iv.up(iv.up(iv.mag(D3) * cubes) / 6.0)
                w4 = iv.up(wmax * wmax)
                fourth = iv.up(iv.up(iv.mag(f.d4(X)) * iv.up(w4 * w4)) / 24.0)
                beyond = iv.up(iv.up(second + third) + fourth)
            else:
                # f''/2 (w^2 - L^2) + f'''(xi)/6 w^3
                second = iv.up(0.5 * iv.up(iv.mag(D2) * iv.up(iv.up(2.0 * iv.up(lx * R)) + iv.up(R * R))))
                third = iv.up(iv.up(iv.mag(f.d3(X)) * iv.up(wmax * iv.up(wmax * wmax))) / 6.0)
                beyond = iv.up(second + third)
            if x.constant:
                r = iv.widen(r, beyond)
            else:
                nonlinear = beyond
        if ulps:
            mz = iv.up(iv.up(iv.mag(F0) + iv.mag(r)) + w)
            if not x.exact_constant:
                mz = iv.up(iv.up(mz + taylor) + (0.0 if nonlinear is None else nonlinear))
            w = iv.up(w + ulps * iv.up(2.0 * U * mz + ETA))
        return self.make(c, a, h, r, w, nonlinear, t)

    def recip(self, y: TM) -> TM:
        """``1 / y``, real arithmetic (a division's rounding is allowed for by the multiply)."""
        Y = iv.hull(self.rng(y), iv.point(y.c))
        if not np.all((Y.lo > 0) | (Y.hi < 0)):
            raise Unsupported("division by a quantity whose range contains 0")
        return self.smooth(y, _RECIP, 0.0)

    def div(self, x: TM, y: TM) -> TM:
        return self.mul(x, self.recip(y))

    def relu(self, w: TM) -> TM:
        """``max(w, 0)`` (exact in floating point): ``lambda w + [0, m]`` over the range of w."""
        W = self.rng(w)
        with np.errstate(invalid="ignore", divide="ignore"):
            lam = np.where(W.lo >= 0, 1.0, np.where(W.hi <= 0, 0.0, W.hi / (W.hi - W.lo)))
        lam = np.clip(np.nan_to_num(lam, nan=0.0), 0.0, 1.0)
        gap = np.maximum(iv.up(iv.up(1.0 - lam) * np.maximum(W.hi, 0.0)), iv.up(-lam * np.minimum(W.lo, 0.0)))
        s = self.scale(w, lam)
        if w.constant:
            r = iv.add(self.rem(s), Iv(np.zeros(s.shape), iv.up(gap)))
            return TM(s.c, s.a, s.h, r.lo, r.hi, s.t)
        return self.make(s.c, s.a, s.h, self.rem(s), np.zeros(s.shape), iv.up(gap), s.t)

    def maximum(self, x: TM, y: TM) -> TM:
        X, Y = self.rng(x), self.rng(y)
        if np.all(X.lo >= Y.hi):
            return x
        if np.all(Y.lo >= X.hi):
            return y
        return self.add(x, self.relu(self.sub(y, x, executed=False)), executed=False)

    def minimum(self, x: TM, y: TM) -> TM:
        return self.neg(self.maximum(self.neg(x), self.neg(y)))

    def compare(self, op: str, x: TM, y: TM):
        """A comparison that holds, or fails, for every value over the ball; else Unsupported."""
        X, Y = self.rng(x), self.rng(y)
        if op in ("lt", "ge"):
            true, false = X.hi < Y.lo, X.lo >= Y.hi
        elif op in ("gt", "le"):
            true, false = X.lo > Y.hi, X.hi <= Y.lo
        elif op in ("eq", "ne"):
            same = (X.lo == X.hi) & (Y.lo == Y.hi) & (X.lo == Y.lo) & x.exact_constant & y.exact_constant
            true, false = same, (X.hi < Y.lo) | (Y.hi < X.lo)
        else:  # pragma: no cover
            raise Unsupported(op)
        if not np.all(true | false):
            raise Unsupported(f"comparison {op} undecided over the set")
        out = np.asarray(true)
        return ~out if op in ("ge", "le", "ne") else out


def _mid(D: Iv):
    return 0.5 * D.lo + 0.5 * D.hi


def _radius(D: Iv, v):
    return iv.up(np.maximum(iv.up(D.hi - v), iv.up(v - D.lo)))


# ---------------------------------------------------------------------------------------
# Elementary functions: value and three derivatives at points, the next two over intervals
# ---------------------------------------------------------------------------------------


class _Fn:
    """``at(c) -> (f, f', f'', f''')`` enclosed at points; ``d3(X)``, ``d4(X)`` over intervals."""

    def __init__(self, at, d3, d4):
        self.at, self.d3, self.d4 = at, d3, d4

    def __call__(self, c):
        return self.at(np.asarray(c, dtype=np.float64))


def _sin_at(c):
    s, co = iv.libm(np.sin, c), iv.libm(np.cos, c)
    return s, co, iv.neg(s), iv.neg(co)


def _cos_at(c):
    s, co = iv.libm(np.sin, c), iv.libm(np.cos, c)
    return co, iv.neg(s), iv.neg(co), s


_SIN = _Fn(_sin_at, lambda X: iv.neg(iv.icos(X)), iv.isin)
_COS = _Fn(_cos_at, iv.isin, iv.icos)


def _recip_at(c):
    r = iv.recip(iv.point(c))
    r2 = iv.sqr(r)
    return r, iv.neg(r2), iv.scale(iv.mul(r2, r), 2.0), iv.neg(iv.scale(iv.sqr(r2), 6.0))


_RECIP = _Fn(_recip_at, lambda X: iv.neg(iv.scale(iv.sqr(iv.sqr(iv.recip(X))), 6.0)),
             lambda X: iv.scale(iv.mul(iv.sqr(iv.sqr(iv.recip(X))), iv.recip(X)), 24.0))


def _sqrt_at(c):
    P = iv.point(c)
    s = iv.isqrt(P)
    inv = iv.recip(s)  # c^-1/2
    ic = iv.recip(P)
    return (s, iv.scale(inv, 0.5), iv.neg(iv.scale(iv.mul(inv, ic), 0.25)),
            iv.scale(iv.mul(iv.mul(inv, ic), ic), 0.375))


_SQRT = _Fn(_sqrt_at,
            lambda X: iv.scale(iv.recip(iv.mul(iv.sqr(X), iv.isqrt(X))), 0.375),
            lambda X: iv.neg(iv.scale(iv.recip(iv.mul(iv.mul(iv.sqr(X), X), iv.isqrt(X))), 0.9375)))


def _exp_at(c):
    e = iv.libm(np.exp, c)
    return e, e, e, e


def _exp_over(X):
    return Iv(iv.libm(np.exp, X.lo).lo, iv.libm(np.exp, X.hi).hi)


_EXP = _Fn(_exp_at, _exp_over, _exp_over)


def _log_at(c):
    r = iv.recip(iv.point(c))
    return iv.libm(np.log, c), r, iv.neg(iv.sqr(r)), iv.scale(iv.mul(iv.sqr(r), r), 2.0)


_LOG = _Fn(_log_at, lambda X: iv.scale(iv.mul(iv.sqr(iv.recip(X)), iv.recip(X)), 2.0),
           lambda X: iv.neg(iv.scale(iv.sqr(iv.sqr(iv.recip(X))), 6.0)))


# ---------------------------------------------------------------------------------------
# The interpreter
# ---------------------------------------------------------------------------------------


def _is_sincos(eqn) -> bool:
    info = getattr(eqn.params["call_jaxpr"].jaxpr, "debug_info", None)
    src = getattr(info, "func_src_info", "") or ""
    return src.startswith("sincos at ") and trig.__file__ in src and len(eqn.outvars) == 2


def _positive(ctx: _Ctx, x: TM, what: str):
    X = iv.hull(ctx.rng(x), iv.point(x.c))
    if not np.all(X.lo > 0):
        raise Unsupported(f"{what} of a range reaching 0")


def _ipow(ctx: _Ctx, x: TM, n: int) -> TM:
    if n == 0:
        return TM(np.ones(x.shape))
    if n < 0:
        return ctx.div(TM(np.ones(x.shape)), _ipow(ctx, x, -n))
    acc = x
    for _ in range(n - 1):
        acc = ctx.mul(acc, x)
    return acc


def _structural(t: TM, f) -> TM:
    """Apply a shape operation ``f(array, trailing_axes)`` to every part of a Taylor model."""
    return TM(f(t.c, 0), None if t.a is None else f(t.a, 1), None if t.h is None else f(t.h, 2),
              None if t.lo is None else f(t.lo, 0), None if t.lo is None else f(t.hi, 0),
              None if t.t is None else f(t.t, 3))


def _full_a(ctx, t: TM):
    """The coefficient array at the pass's current width (zeros where there is none)."""
    width = ctx.m + ctx.k
    if t.a is None:
        return np.zeros(t.shape + (width,))
    return np.broadcast_to(ctx.pad(t.a), t.shape + (width,))


def _full_h(ctx, t: TM):
    if t.h is None:
        return np.zeros(t.shape + (ctx.m, ctx.m))
    return np.broadcast_to(t.h, t.shape + (ctx.m, ctx.m))


def _full_t(ctx, t: TM):
    if t.t is None:
        return np.zeros(t.shape + (ctx.m,) * 3)
    return np.broadcast_to(t.t, t.shape + (ctx.m,) * 3)


def _full_r(t: TM):
    if t.lo is None:
        z = np.zeros(t.shape)
        return z, z
    return np.broadcast_to(t.lo, t.shape), np.broadcast_to(t.hi, t.shape)


def _combine(ctx, ts, f):
    """Apply ``f(list_of_arrays, trailing_axes)`` (concatenate, stack, select) across Taylor models."""
    c = f([t.c for t in ts], 0)
    a = None if all(t.a is None for t in ts) else f([_full_a(ctx, t) for t in ts], 1)
    h = None if all(t.h is None for t in ts) else f([_full_h(ctx, t) for t in ts], 2)
    tt = None if all(t.t is None for t in ts) else f([_full_t(ctx, t) for t in ts], 3)
    if all(t.lo is None for t in ts):
        return TM(c, a, h, t=tt)
    rs = [_full_r(t) for t in ts]
    return TM(c, a, h, f([r[0] for r in rs], 0), f([r[1] for r in rs], 0), tt)


def _broadcast_in_dim(arr, trailing, shape, dims):
    extra = arr.shape[arr.ndim - trailing:] if trailing else ()
    shape = tuple(shape) + extra
    nd = len(shape) - trailing
    dims = tuple(dims) + tuple(range(nd, nd + trailing))
    expanded = [1] * len(shape)
    for i, d in enumerate(dims):
        expanded[d] = arr.shape[i]
    return np.broadcast_to(np.reshape(arr, expanded), shape)


def _slice(arr, trailing, start, limit, strides):
    strides = strides or (1,) * len(start)
    idx = tuple(slice(s, l, st) for s, l, st in zip(start, limit, strides))
    return arr[idx + (slice(None),) * trailing]


def _transpose(arr, trailing, perm):
    nd = arr.ndim - trailing
    return np.transpose(arr, tuple(perm) + tuple(range(nd, nd + trailing)))


def _reshape(arr, trailing, sizes):
    extra = arr.shape[arr.ndim - trailing:] if trailing else ()
    return np.reshape(arr, tuple(sizes) + extra)


def _einsum_spec(lhs_nd, rhs_nd, dims):
    (lc, rc), (lb, rb) = dims
    letters = iter("abcdefghijklmnopqrstuvw")
    lhs = [None] * lhs_nd
    rhs = [None] * rhs_nd
    out = []
    for i, j in zip(lb, rb):
        ch = next(letters)
        lhs[i] = rhs[j] = ch
        out.append(ch)
    for i, j in zip(lc, rc):
        ch = next(letters)
        lhs[i] = rhs[j] = ch
    for i in range(lhs_nd):
        if lhs[i] is None:
            lhs[i] = next(letters)
            out.append(lhs[i])
    for j in range(rhs_nd):
        if rhs[j] is None:
            rhs[j] = next(letters)
            out.append(rhs[j])
    return "".join(lhs), "".join(rhs), "".join(out)


def _dot_general(ctx: _Ctx, lhs: TM, rhs: TM, dims) -> TM:
    """``dot_general`` with one operand free of ``y`` (a gain matrix), any order of summation."""
    swap = not lhs.constant
    if swap and not rhs.constant:
        raise Unsupported("dot_general of two state-dependent operands")
    ls, rs, out = _einsum_spec(lhs.c.ndim, rhs.c.ndim, dims)
    (lc, _), _ = dims
    k = int(np.prod([lhs.c.shape[i] for i in lc])) if lc else 1
    mat, x = (rhs, lhs) if swap else (lhs, rhs)
    m_s, x_s = (rs, ls) if swap else (ls, rs)

    def ein(p, q, trailing=0):
        tr = "xyz"[:trailing]
        return np.einsum(f"{m_s},{x_s}{tr}->{out}{tr}", p, q)

    A = mat.c
    absA = np.abs(A)
    c = ein(A, x.c)
    gk = iv.gamma(k + 2)
    w = iv.up(gk * ein(absA, np.abs(x.c)) + k * ETA)
    a = None if x.a is None else ein(A, x.a, 1)
    h = None if x.h is None else ein(A, x.h, 2)
    t = None if x.t is None else ein(A, x.t, 3)
    w = iv.up(w + ctx.coef_err(None if a is None else iv.up(gk * ein(absA, np.abs(x.a), 1) + k * ETA),
                               None if h is None else iv.up(gk * ein(absA, np.abs(x.h), 2) + k * ETA),
                               None if t is None else iv.up(gk * ein(absA, np.abs(x.t), 3) + k * ETA)))
    xm = ctx.mag(x)
    rl, rh = _full_r(x)
    rmid = 0.5 * rl + 0.5 * rh
    rrad = iv.up(np.maximum(iv.up(rh - rmid), iv.up(rmid - rl)))
    r_c = ein(A, rmid)
    r_w = iv.up(ein(absA, rrad) * (1 + 2 * gk) + gk * ein(absA, np.abs(rmid)) + k * ETA)
    if mat.lo is not None:  # the gain matrix itself carries a remainder
        al, ah = _full_r(mat)
        r_w = iv.up(r_w + ein(np.maximum(np.abs(al), np.abs(ah)), xm) * (1 + 2 * gk))
    # executed: any summation order, gamma_k of the sum of magnitudes
    w = iv.up(w + iv.up(ctx.rnd.arith * 0.5 * gk * ein(absA, xm) * (1 + 2 * gk) + k * ETA))
    return ctx.make(c, a, h, iv.widen(iv.point(r_c), r_w), w, t=t)


def _reduce_sum(ctx: _Ctx, x: TM, axes) -> TM:
    axes = tuple(axes)
    k = int(np.prod([x.shape[i] for i in axes])) if axes else 1
    gk = iv.gamma(k + 2)
    c = np.sum(x.c, axis=axes)
    w = iv.up(gk * np.sum(np.abs(x.c), axis=axes) + k * ETA)
    a = None if x.a is None else np.sum(x.a, axis=axes)
    h = None if x.h is None else np.sum(x.h, axis=axes)
    t = None if x.t is None else np.sum(x.t, axis=axes)
    w = iv.up(w + ctx.coef_err(None if a is None else iv.up(gk * np.sum(np.abs(x.a), axis=axes) + k * ETA),
                               None if h is None else iv.up(gk * np.sum(np.abs(x.h), axis=axes) + k * ETA),
                               None if t is None else iv.up(gk * np.sum(np.abs(x.t), axis=axes) + k * ETA)))
    rl, rh = _full_r(x)
    r = Iv(iv.down(np.sum(rl, axis=axes) - gk * np.sum(np.abs(rl), axis=axes) - k * ETA),
           iv.up(np.sum(rh, axis=axes) + gk * np.sum(np.abs(rh), axis=axes) + k * ETA))
    w = iv.up(w + iv.up(ctx.rnd.arith * 0.5 * gk * np.sum(ctx.mag(x), axis=axes) * (1 + 2 * gk) + k * ETA))
    return ctx.make(c, a, h, r, w, t=t)


_STRUCTURAL = {
    "broadcast_in_dim": lambda p: lambda a, tr: _broadcast_in_dim(a, tr, p["shape"], p["broadcast_dimensions"]),
    "reshape": lambda p: lambda a, tr: _reshape(a, tr, p["new_sizes"]),
    "squeeze": lambda p: lambda a, tr: np.squeeze(a, axis=tuple(p["dimensions"])),
    "expand_dims": lambda p: lambda a, tr: np.expand_dims(a, tuple(p["dimensions"])),
    "transpose": lambda p: lambda a, tr: _transpose(a, tr, p["permutation"]),
    "slice": lambda p: lambda a, tr: _slice(a, tr, p["start_indices"], p["limit_indices"], p["strides"]),
    "rev": lambda p: lambda a, tr: np.flip(a, axis=tuple(p["dimensions"])),
}


def _eval_jaxpr(ctx: _Ctx, jaxpr, consts, args):
    env = {}

    def read(v):
        if isinstance(v, _Literal):
            return TM(np.asarray(v.val, dtype=np.float64))
        return env[v]

    for v, val in zip(jaxpr.constvars, consts):
        env[v] = val if isinstance(val, TM) else TM(np.asarray(val, dtype=np.float64))
    for v, val in zip(jaxpr.invars, args):
        env[v] = val
    cache = ctx.cache
    for eqn in jaxpr.eqns:
        ctx.where = eqn
        ins = [read(v) for v in eqn.invars]
        # an equation of constants (parameters, literals) gives the same result in every pass
        if cache is not None and all(isinstance(x, TM) and x.constant for x in ins):
            key = (ctx.path, id(eqn))
            outs = cache.get(key)
            if outs is None:
                outs = cache[key] = _eval_eqn(ctx, eqn, ins)
        else:
            outs = _eval_eqn(ctx, eqn, ins)
        for v, o in zip(eqn.outvars, outs):
            env[v] = o
    return [read(v) for v in jaxpr.outvars]


def _call(ctx: _Ctx, eqn, jaxpr, consts, ins):
    """Evaluate a sub-jaxpr; its equations are keyed by the call site in the constants' cache."""
    path = ctx.path
    ctx.path = path + (id(eqn),)
    try:
        return _eval_jaxpr(ctx, jaxpr, consts, ins)
    finally:
        ctx.path = path


def _float_var(v):
    dt = getattr(getattr(v, "aval", None), "dtype", None)
    return dt is None or dt == np.float64 or dt == np.bool_


def _eval_eqn(ctx: _Ctx, eqn, ins):
    name = eqn.primitive.name
    p = eqn.params
    for v in eqn.outvars:
        if not _float_var(v):
            raise Unsupported(f"{name}: non-float64 result {v.aval}")
    if name in ("jit", "pjit", "closed_call", "core_call"):
        cj = p.get("jaxpr") or p.get("call_jaxpr")
        inner = cj.jaxpr if hasattr(cj, "jaxpr") else cj
        return _call(ctx, eqn, inner, getattr(cj, "consts", ()), ins)
    if name == "custom_jvp_call":
        if _is_sincos(eqn):
            x = ins[-1]
            if not np.all(ctx.mag(x) <= ctx.rnd.sincos_limit):
                raise Unsupported("sincos beyond its accuracy range")
            return [ctx.smooth(x, _SIN, ctx.rnd.sincos), ctx.smooth(x, _COS, ctx.rnd.sincos)]
        cj = p["call_jaxpr"]
        return _call(ctx, eqn, cj.jaxpr, cj.consts, ins)
    if name in _STRUCTURAL:
        if isinstance(ins[0], np.ndarray):
            raise Unsupported(f"{name} of booleans")
        return [_structural(ins[0], _STRUCTURAL[name](p))]
    if name in ("convert_element_type", "copy", "copy_p"):
        return list(ins)
    if name == "concatenate":
        return [_combine(ctx, ins, lambda arrs, tr: np.concatenate(arrs, axis=p["dimension"]))]
    if name == "stack":
        return [_combine(ctx, ins, lambda arrs, tr: np.stack(arrs, axis=p["axis"]))]
    if name == "select_n":
        pred, *cases = ins
        if not isinstance(pred, np.ndarray):
            raise Unsupported("select_n on a state-dependent predicate")
        shape = np.broadcast_shapes(*[t.shape for t in cases])
        which = np.broadcast_to(pred.astype(int), shape)
        return [_combine(ctx, cases, lambda arrs, tr: np.choose(
            which.reshape(which.shape + (1,) * tr),
            [np.broadcast_to(x, shape + x.shape[x.ndim - tr:] if tr else shape) for x in arrs]))]
    if name in ("lt", "le", "gt", "ge", "eq", "ne"):
        a, b = ins
        if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            raise Unsupported(f"{name} on booleans")
        return [ctx.compare(name, a, b)]
    if name in ("and", "or", "not"):
        if not all(isinstance(a, np.ndarray) for a in ins):
            raise Unsupported(name)
        f = {"and": np.logical_and, "or": np.logical_or, "not": np.logical_not}[name]
        return [f(*ins)]
    if any(isinstance(a, np.ndarray) for a in ins):
        raise Unsupported(f"{name} on booleans")
    if name == "add":
        return [ctx.add(*ins)]
    if name == "sub":
        return [ctx.sub(*ins)]
    if name == "mul":
        return [ctx.mul(*ins)]
    if name == "div":
        return [ctx.div(*ins)]
    if name == "neg":
        return [ctx.neg(ins[0])]
    if name == "integer_pow":
        return [_ipow(ctx, ins[0], int(p["y"]))]
    if name == "square":
        return [ctx.mul(ins[0], ins[0])]
    if name == "max":
        return [ctx.maximum(*ins)]
    if name == "min":
        return [ctx.minimum(*ins)]
    if name == "clamp":
        lo, x, hi = ins
        return [ctx.minimum(ctx.maximum(x, lo), hi)]
    if name == "abs":
        return [ctx.maximum(ins[0], ctx.neg(ins[0]))]
    if name == "sin":
        return [ctx.smooth(ins[0], _SIN, ctx.rnd.libm)]
    if name == "cos":
        return [ctx.smooth(ins[0], _COS, ctx.rnd.libm)]
    if name == "sqrt":
        _positive(ctx, ins[0], "sqrt")
        return [ctx.smooth(ins[0], _SQRT, ctx.rnd.libm)]
    if name == "exp":
        return [ctx.smooth(ins[0], _EXP, ctx.rnd.libm)]
    if name == "log":
        _positive(ctx, ins[0], "log")
        return [ctx.smooth(ins[0], _LOG, ctx.rnd.libm)]
    if name == "atan2":
        a, b = ins
        if not (a.exact_constant and b.exact_constant):
            raise Unsupported("atan2 of state-dependent arguments")
        v = iv.libm(lambda z: np.arctan2(a.c, b.c), a.c)
        c = 0.5 * v.lo + 0.5 * v.hi
        w = iv.up(ctx.rnd.libm * iv.up(2 * U * iv.mag(v) + ETA))
        return [ctx.make(c, None, None, iv.sub(v, iv.point(c)), w)]
    if name == "dot_general":
        return [_dot_general(ctx, ins[0], ins[1], p["dimension_numbers"])]
    if name == "reduce_sum":
        return [_reduce_sum(ctx, ins[0], p["axes"])]
    raise Unsupported(f"primitive {name}")


# ---------------------------------------------------------------------------------------
# The step map, its enclosure and the proof
# ---------------------------------------------------------------------------------------


class StepProgram(NamedTuple):
    """The sweep's step map as a jaxpr with its non-state arguments.

    Attributes:
        jaxpr: closed jaxpr of ``step_batch(plant, controller, comps, dt)`` for one lane
            (``comps`` of (1,) arrays).
        args: the flat arguments (numpy), ``None`` at the state components.
        state_slots: positions of the n state components among the arguments.
        cache: results of the step's equations of constants (filled by the first pass).
        lanes: the lanes it was traced for (states stepped side by side).
    """

    jaxpr: object
    args: tuple
    state_slots: tuple
    cache: dict
    lanes: int = 1


def step_program(plant, controller, dt, lanes: int = 1) -> StepProgram:
    """Trace the sweep's step (:func:`jaxacrobot.roa.sweep.step_batch`) for ``lanes`` lanes.

    Args:
        plant: the :class:`~jaxacrobot.model.plant.Plant` (its parameters become arguments).
        controller: the controller.
        dt: the sweep's RK4 step (s).
        lanes: states stepped side by side (:func:`enclose_steps`); pick a size no other
            axis of the step has (e.g. a prime above the state count).

    Raises:
        Unsupported: an argument is not float64.
        ValueError: ``lanes`` not an int >= 1.
    """
    if not (isinstance(lanes, int) and lanes >= 1):
        raise ValueError(f"lanes: must be an int >= 1, got {lanes!r}")
    n = plant.n_states + controller.state_size
    comps = tuple(jnp.zeros((lanes,), jnp.float64) for _ in range(n))
    dt_arg = jnp.asarray(dt, dtype=jnp.float64)  # as the sweep passes it
    leaves = jax.tree.leaves((plant, controller, comps, dt_arg))
    n_before = len(jax.tree.leaves((plant, controller)))
    closed = jax.make_jaxpr(step_batch)(plant, controller, comps, dt_arg)
    if len(closed.jaxpr.invars) != len(leaves):  # pragma: no cover - jaxpr conventions
        raise Unsupported("unexpected jaxpr arguments")
    for v in closed.jaxpr.invars:
        if not _float_var(v):
            raise Unsupported(f"non-float64 argument {v.aval}")
    args = tuple(None if n_before <= i < n_before + n else np.asarray(v, dtype=np.float64)
                 for i, v in enumerate(leaves))
    return StepProgram(closed, args, tuple(range(n_before, n_before + n)), {}, lanes)


class Enclosure(NamedTuple):
    """``S(xi_eq + T y) in c + A y + q(y) / 2 + t(y) / 6 + E eps + [lo, hi]`` for ``|y| <= rho``.

    ``S`` is the floating-point step as the sweep executes it, ``q_i(y) = y^T H[i] y``,
    ``t_i(y) = C[i][y, y, y]`` (zero for a second-order pass), ``eps`` the pass's noise
    symbols (functions of ``y`` with ``|eps_k| <= 1``).
    """

    c: np.ndarray
    A: np.ndarray
    H: np.ndarray
    C: np.ndarray
    E: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    sources: list


#: Largest dimension enclosed to third order (the cubic tensors have n^3 entries per quantity).
THIRD_ORDER_MAX_STATES = 8


def enclose_step(program: StepProgram, xi_eq, T, rho: float, rounding: Rounding = Rounding(),
                 order: int | None = None) -> Enclosure:
    """Enclose the floating-point step over the ellipsoid ``{xi_eq + T y : |y|_2 <= rho}``.

    Args:
        program: the step (:func:`step_program`, one lane).
        xi_eq: the centre.
        T: (n, n) the ellipsoid's frame.
        rho: the radius.
        rounding: the per-operation rounding allowances.
        order: 2 or 3, the polynomial order kept exactly; default 3 up to
            :data:`THIRD_ORDER_MAX_STATES` states, else 2. Order 1 (the linear part only) is
            for ``rho = 0``, the value and Jacobian at ``xi_eq``.

    Raises:
        Unsupported: the step uses an operation the interpreter cannot bound there
            (e.g. a division by a range reaching 0, an undecided comparison).
    """
    if program.lanes != 1:
        raise ValueError(f"program: traced for {program.lanes} lanes; enclose_steps encloses several sets")
    enc = _enclose(program, np.asarray(xi_eq, dtype=np.float64)[None], T, rho, rounding, order)
    return Enclosure(*[x if isinstance(x, list) else x[0] for x in enc])


def enclose_steps(program: StepProgram, centers, T, rho: float, rounding: Rounding = Rounding(),
                  order: int | None = None) -> Enclosure:
    """Enclose the step over ``program.lanes`` balls ``{centers[b] + T y : |y|_2 <= rho}`` at once.

    One pass of the interpreter over the step traced for that many lanes; each lane is
    enclosed as :func:`enclose_step` encloses one set (lanes never mix, so each lane's
    noise symbols are its own).

    Returns:
        An :class:`Enclosure` whose arrays carry a leading lane axis (``E``'s symbols are
        each lane's own).

    Raises:
        Unsupported: as :func:`enclose_step`, for any lane.
        ValueError: ``centers`` not of shape ``(program.lanes, n)``.
    """
    centers = np.asarray(centers, dtype=np.float64)
    if centers.shape != (program.lanes, len(program.state_slots)):
        raise ValueError(f"centers: expected shape ({program.lanes}, {len(program.state_slots)}), "
                         f"got {centers.shape}")
    return _enclose(program, centers, T, rho, rounding, order)


def _enclose(program, centers, T, rho, rounding, order):
    T = np.asarray(T, dtype=np.float64)
    n, m = T.shape
    L = program.lanes
    if order is None:
        order = 3 if m <= THIRD_ORDER_MAX_STATES else 2
    if order not in (1, 2, 3) or (order == 1 and rho != 0):
        raise ValueError(f"order: must be 2 or 3 (or 1 with rho = 0), got {order!r}")
    ctx = _Ctx(m, rho, rounding, order, L)
    ctx.cache = program.cache.setdefault(tuple(rounding), {})
    args = list(program.args)
    for i, slot in enumerate(program.state_slots):
        # exact: xi = centre + T y
        args[slot] = TM(centers[:, i].copy(), np.broadcast_to(T[i], (L, m)).copy())
    args = [a if isinstance(a, TM) else TM(a) for a in args]
    with np.errstate(over="ignore", invalid="ignore"):
        outs = _eval_jaxpr(ctx, program.jaxpr.jaxpr, program.jaxpr.consts, args)
    if len(outs) != n:  # pragma: no cover
        raise Unsupported("unexpected outputs")

    def lanes(arr, tail):
        return np.reshape(np.broadcast_to(arr, (L,) + tail) if np.ndim(arr) == len(tail) else arr, (L,) + tail)

    width = m + ctx.k
    c = np.stack([lanes(o.c, ()) for o in outs], axis=1)
    a = np.stack([lanes(_full_a(ctx, o), (width,)) for o in outs], axis=1)
    H = np.stack([lanes(_full_h(ctx, o), (m, m)) for o in outs], axis=1)
    C = np.stack([lanes(_full_t(ctx, o), (m, m, m)) for o in outs], axis=1)
    lo = np.stack([lanes(_full_r(o)[0], ()) for o in outs], axis=1)
    hi = np.stack([lanes(_full_r(o)[1], ()) for o in outs], axis=1)
    for v in (c, a, H, C, lo, hi):
        if not np.all(np.isfinite(v)):
            raise Unsupported("non-finite enclosure")
    return Enclosure(c, a[..., :m], H, C, a[..., m:], lo, hi, ctx.sources)


class Frame(NamedTuple):
    """Coordinates ``d = T y`` in which ``V(d) = d^T P d`` is nearly ``|y|^2``.

    Attributes:
        T: (n, n) float matrix, approximately ``L^-T`` for ``P = L L^T``.
        Q: interval enclosure of ``T^T P T`` (so ``V(T y) = y^T Q y``).
        lam_T: verified lower bound on ``lambda_min(T^T P T)``: ``V(d) <= c`` implies
            ``|y| <= sqrt(c / lam_T)``.
        abs_ratio: verified upper bound on ``|d|^T |P| |d| / V(d)`` (for the rounding of
            the sweep's own test of ``V``).
    """

    T: np.ndarray
    Q: Iv
    lam_T: float
    abs_ratio: float


def ellipsoid_frame(P) -> Frame | None:
    """The frame of a symmetric positive-definite ``P``, or None if that cannot be verified."""
    P = np.asarray(P, dtype=np.float64)
    try:
        L = np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        return None
    T = np.linalg.inv(L.T)
    if not np.all(np.isfinite(T)):
        return None
    Pi = iv.point(P)
    Q = iv.matmul(iv.matmul(iv.point(T.T), Pi), iv.point(T))
    lam_T = iv.lambda_min_lower(Q)
    lam_P = iv.lambda_min_lower(Pi)
    if not (lam_T > 0 and lam_P > 0):
        return None
    # |d|^T |P| |d| <= rho(|P|) |d|^2 <= rho(|P|) / lambda_min(P) V(d); rho(|P|) <= max row sum
    abs_ratio = float(iv.up(np.max(iv.sum_up(np.abs(P), axis=1)) / lam_P))
    return Frame(T, Q, float(lam_T), abs_ratio)


def decrease_bound(A, P, Q: Iv):
    """``(mu, K, kappa)``: verified ``H_d = Q - A^T P A >= mu Q`` and ``K H_d K^T >= kappa I``.

    ``K`` is a float matrix (``chol(H_d)^-1``), so that ``l^T H_d^-1 l <= |K l|^2 / kappa``.
    ``mu = -inf`` when no decrease can be verified.
    """
    A = np.asarray(A, dtype=np.float64)
    G = iv.matmul(iv.matmul(iv.point(A.T), iv.point(P)), iv.point(A))
    Hd = iv.sub(Q, G)
    sym = lambda M: 0.5 * (M + M.T)
    Hm, Qm = sym(0.5 * Hd.lo + 0.5 * Hd.hi), sym(0.5 * Q.lo + 0.5 * Q.hi)
    try:
        import scipy.linalg  # here: a command whose certificate is kept never loads it

        mu_est = float(scipy.linalg.eigh(Hm, Qm, eigvals_only=True)[0])
        C = np.linalg.cholesky(Hm)
    except (np.linalg.LinAlgError, ValueError):
        return -math.inf, None, -math.inf
    if not mu_est > 0:
        return -math.inf, None, -math.inf
    mu = -math.inf
    for f in (1e-6, 1e-4, 1e-2, 0.1, 0.5):
        cand = mu_est * (1.0 - f)
        if iv.lambda_min_lower(iv.sub(Hd, iv.scale(Q, cand))) >= 0:
            mu = cand
            break
    K = np.linalg.inv(C)
    kappa = iv.lambda_min_lower(iv.matmul(iv.matmul(iv.point(K), Hd), iv.point(K.T)))
    if not (mu > 0 and kappa > 0):
        return -math.inf, None, -math.inf
    return mu, K, kappa


def _sym_norm_upper(B: Iv) -> float:
    """Upper bound on the spectral norm of every symmetric matrix in ``B``."""
    lo_min = iv.lambda_min_lower(B)
    lo_max = iv.lambda_min_lower(iv.neg(B))
    if not (math.isfinite(lo_min) and math.isfinite(lo_max)):
        return math.inf
    return float(iv.up(max(-lo_min, -lo_max, 0.0)))


def _lambda_max_upper(G: Iv) -> float:
    lam = iv.lambda_min_lower(iv.neg(G))
    return float(iv.up(max(-lam, 0.0))) if math.isfinite(lam) else math.inf


def _combine_forms(W: Iv, F: np.ndarray) -> Iv:
    """``B_j = sum_i W_ji F[i]`` for an interval ``W`` and float forms ``F`` (n, m, ...)."""
    n = F.shape[0]
    Wm = _mid(W)
    Wr = _radius(W, Wm)
    flat = F.reshape(n, -1)
    g = iv.gamma(n + 2)
    Bm = Wm @ flat
    Br = iv.up((Wr @ np.abs(flat) + g * (np.abs(Wm) @ np.abs(flat))) * (1 + 2 * g) + n * ETA)
    shape = (W.lo.shape[0],) + F.shape[1:]
    return Iv(iv.down(Bm - Br).reshape(shape), iv.up(Bm + Br).reshape(shape))


def _sigma_max_upper(M: Iv) -> float:
    """Upper bound on the largest singular value of every matrix in ``M`` (rows x cols)."""
    if M.lo.shape[0] <= M.lo.shape[1]:
        G = iv.matmul(M, Iv(M.lo.T, M.hi.T))
    else:
        G = iv.matmul(Iv(M.lo.T, M.hi.T), M)
    return float(iv.up(math.sqrt(_lambda_max_upper(G))))


def _form_gain(W: Iv, F: np.ndarray) -> float:
    """Upper bound on ``max_{|y| = 1} |W f(y)|`` for forms ``f_i(y) = F[i][y, ..., y]`` of degree 2 or 3.

    The smaller of ``sqrt(sum_j |B_j|^2)`` (``B_j = sum_i W_ji F[i]``, ``|.|`` the spectral
    norm of a symmetric matrix, or for a cubic tensor that of its ``m x m^2`` unfolding,
    which bounds the tensor's) and the largest singular value of the matrix whose rows
    are the ``vec(B_j)`` (``|W f(y)| = |[vec B_j] vec(y (x) ... (x) y)|``).
    """
    if not np.any(F):
        return 0.0
    m = F.shape[1]
    B = _combine_forms(W, F)
    rows = W.lo.shape[0]
    g2 = _sigma_max_upper(Iv(B.lo.reshape(rows, -1), B.hi.reshape(rows, -1)))
    if m > THIRD_ORDER_MAX_STATES:
        return g2  # one eigenvalue bound per row would cost more than it gains
    if F.ndim == 3:
        norms = [_sym_norm_upper(Iv(B.lo[j], B.hi[j])) for j in range(rows)]
    else:
        norms = [_sigma_max_upper(Iv(B.lo[j].reshape(m, m * m), B.hi[j].reshape(m, m * m))) for j in range(rows)]
    return min(float(iv.norm_up(np.array(norms))), g2)


def _cubic_form_gain(APt: Iv, H: np.ndarray) -> float:
    """Upper bound on ``max_{|y| = 1} y^T (A^T P) q(y)``, ``q_i(y) = y^T H[i] y`` (a cubic form).

    The form's symmetric tensor ``C_abc`` is bounded by the spectral norm of its
    ``m x m^2`` unfolding.
    """
    if not np.any(H):
        return 0.0
    m = H.shape[1]
    C = _combine_forms(APt, H)  # C[a, b, c] = sum_i (A^T P)_ai H_i[b, c], symmetric in b, c
    perm = lambda M: (M, np.transpose(M, (1, 2, 0)), np.transpose(M, (2, 0, 1)))
    lo = iv.down(sum(perm(C.lo)) / 3.0)
    hi = iv.up(sum(perm(C.hi)) / 3.0)
    lo, hi = iv.down(lo - 4 * U * np.abs(lo)), iv.up(hi + 4 * U * np.abs(hi))
    return _sigma_max_upper(Iv(lo.reshape(m, m * m), hi.reshape(m, m * m)))


class LevelProof(NamedTuple):
    """The outcome of :func:`prove_level` (all bounds verified, rounded outward).

    With ``d = T y`` and ``d' = S(xi_eq + d) - xi_eq = A y + z``, where
    ``z = q(y) / 2 + t(y) / 6 + E eps + b`` is the nonlinear, noise and box part,
    ``V(d') = V(d) - y^T H_d y + 2 (A y)^T P z + V(z)`` exactly, with
    ``H_d = T^T P T - A^T P A``. Verified: ``H_d >= mu T^T P T`` (so ``y^T H_d y >= mu V(d)``),
    ``2 (A y)^T P (z - q/2) <= 2 beta_rest sqrt(y^T H_d y)``, ``V(z) <= vz``, and for the
    quadratic part either ``(A y)^T P q(y) <= 2 beta_q sqrt(y^T H_d y)`` (test A:
    ``sqrt(mu c) >= beta + sqrt(beta^2 + vz)``, ``beta = beta_q + beta_rest``) or
    ``(A y)^T P q(y) <= kappa3 |y|^3`` (test B: ``mu c >= kappa3 rho^3 + 2 beta_rest
    sqrt(mu c) + vz``). Either gives ``V(d') <= c`` for every ``V(d) <= c``
    (docs/certificate.md).

    Attributes:
        level: the level c tried (V's units).
        holds: whether ``E_c`` is proven invariant and inside the tolerance band.
        rho: radius in the frame's coordinates, ``sqrt(c / lam_T)``.
        mu: the linear part's verified relative decrease per step.
        beta: ``beta_q + beta_rest`` (test A's cross-term bound).
        beta_quadratic: ``beta_q``, the quadratic part's share.
        vz: bound on ``V(z)``.
        margin: the better test's slack, relative to ``mu c`` (>= 0 when invariant).
        q1_extent: bound on ``|q1 - q1*|`` over ``E_c`` (rad).
        symbols: noise symbols of the enclosure.
        reason: why it fails ("" when it holds).
        kappa3: the cubic-form bound of test B.
        order: the enclosure's polynomial order.
        decrease: ``(A, (mu, K, kappa))`` of :func:`decrease_bound`, for the next level.
    """

    level: float
    holds: bool
    rho: float
    mu: float
    beta: float
    beta_quadratic: float
    vz: float
    margin: float
    q1_extent: float
    symbols: int
    reason: str
    kappa3: float = math.nan
    order: int = 2
    decrease: tuple | None = None


def prove_level(program: StepProgram, P, xi_eq, frame: Frame, level: float, *, q1_star: float, tolerance: float,
                rounding: Rounding = Rounding(), decrease=None, order: int | None = None) -> LevelProof:
    """Try to prove ``E_c = {(xi - xi_eq)^T P (xi - xi_eq) <= level}`` invariant under the float step.

    Args:
        program: the step (:func:`step_program`).
        P: the Lyapunov matrix.
        xi_eq: the centre of the ellipsoid.
        frame: :func:`ellipsoid_frame` of ``P``.
        level: the level c (> 0).
        q1_star: the angle the sweep's tolerance is measured from (rad).
        tolerance: the tolerance (rad); ``|q1 - q1_star| <= tolerance (1 - 4u)`` on ``E_c``.
        rounding: the per-operation rounding allowances.
        decrease: ``(A, decrease_bound(A, P, frame.Q))`` from an earlier level, reused when
            the enclosure's linear part is the same ``A``.
        order: the enclosure's order (:func:`enclose_step`).
    """
    P = np.asarray(P, dtype=np.float64)
    xi_eq = np.asarray(xi_eq, dtype=np.float64)
    n = P.shape[0]
    rho = float(iv.up(math.sqrt(iv.up(level / frame.lam_T))))
    rho2 = float(iv.up(rho * rho))
    rho3 = float(iv.up(rho2 * rho))
    ext = float(iv.up(rho * iv.norm_up(frame.T[0])))
    extent = float(iv.up(float(iv.up(abs(float(xi_eq[0]) - float(q1_star)))) + ext))
    nan = math.nan

    def fail(why, mu=nan, beta=nan, bq=nan, vz=nan, margin=nan, k=0, k3=nan, o=0):
        return LevelProof(level, False, rho, mu, beta, bq, vz, margin, extent, k, why, k3, o)

    if not extent <= tolerance * (1.0 - 4.0 * U):
        return fail("outside the tolerance band")
    try:
        enc = enclose_step(program, xi_eq, frame.T, rho, rounding, order)
    except Unsupported as e:
        return fail(f"no enclosure: {e}")
    o = 3 if np.any(enc.C) else (order or (3 if n <= THIRD_ORDER_MAX_STATES else 2))
    k = enc.E.shape[1]
    if decrease is not None and np.array_equal(decrease[0], enc.A):
        mu, K, kappa = decrease[1]
    else:
        mu, K, kappa = decrease_bound(enc.A, P, frame.Q)
    if not mu > 0:
        return fail("no verified decrease of the linear part", k=k, o=o)
    dec = (enc.A, (mu, K, kappa))
    sk = float(iv.down(math.sqrt(iv.down(kappa))))
    APt = iv.matmul(iv.point(enc.A.T), iv.point(P))
    # W = K A^T P / sqrt(kappa): |(A y)^T P v| <= sqrt(y^T H_d y) |W v|
    W = iv.matmul(iv.point(K), APt)
    W = Iv(iv.down(W.lo / sk), iv.up(W.hi / sk))
    # quadratic part, test A: (A y)^T P q(y) <= sqrt(h) rho^2 gamma2; test B: <= kappa3 rho^3
    bq = float(iv.up(0.5 * iv.up(rho2 * _form_gain(W, enc.H))))
    k3 = _cubic_form_gain(APt, enc.H)
    # cubic part: 2 (A y)^T P t(y) / 6 <= 2 sqrt(h) rho^3 gamma3 / 6
    bc = float(iv.up(iv.up(rho3 * _form_gain(W, enc.C)) / 6.0))
    # noise symbols and the box b = (c - xi_eq) + [lo, hi]
    b = iv.add(iv.sub(iv.point(enc.c), iv.point(xi_eq)), Iv(enc.lo, enc.hi))
    mb = iv.mag(b)
    cols = iv.matmul(W, iv.point(np.concatenate([enc.E, np.diag(mb)], axis=1)))
    brest = float(iv.up(bc + float(iv.sum_up(iv.norm_up(iv.mag(cols), axis=0)))))
    beta = float(iv.up(bq + brest))
    # V(z) <= (|q/2|_P + |t/6|_P + sum_k |E_k|_P + |b|_P)^2, each |v|_P <= sqrt(|v|^T |P| |v|)
    absP = np.abs(P)
    gP = iv.gamma(n * n + 2)

    def pnorm(v):
        return float(iv.up(math.sqrt(float(iv.up(float(v @ absP @ v) * (1 + 2 * gP) + 1e-300)))))

    qv = iv.up(0.5 * rho2 * iv.norm_up(enc.H.reshape(n, -1)))  # |q_i(y)| <= |H_i|_F |y|^2
    tv = iv.up(rho3 * iv.norm_up(enc.C.reshape(n, -1)) / 6.0)
    Ek = np.abs(enc.E)
    pn = iv.up(np.sqrt(iv.up(np.sum(Ek * (absP @ Ek), axis=0) * (1 + 2 * gP))) * (1 + 2 * U))
    tot = iv.up(iv.up(iv.up(pnorm(qv) + pnorm(tv)) + float(iv.sum_up(pn))) + pnorm(mb))
    vz = float(iv.up(iv.up(tot * tot) * (1 + 4 * U)))
    muc = float(iv.down(mu * level))
    smc = float(iv.down(math.sqrt(muc)))
    # test A
    lhs_a = float(iv.up(beta + iv.up(math.sqrt(iv.up(beta * beta + vz)))))
    margin_a = (smc - lhs_a) * smc / muc if muc > 0 else -math.inf
    # test B
    lhs_b = float(iv.up(iv.up(iv.up(k3 * rho3) + iv.up(2.0 * iv.up(brest * float(iv.up(math.sqrt(mu * level))))))
                        + vz))
    margin_b = (muc - lhs_b) / muc if muc > 0 else -math.inf
    margin = max(margin_a, margin_b)
    if not (lhs_a <= smc or lhs_b <= muc):
        return fail("the step may leave the set", mu, beta, bq, vz, margin, k, k3, o)._replace(decrease=dec)
    return LevelProof(level, True, rho, mu, beta, bq, vz, margin, extent, k, "", k3, o, dec)

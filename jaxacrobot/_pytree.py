"""Frozen dataclasses as JAX pytrees, and the checks of their physical fields.

:func:`pytree` registers a frozen dataclass with JAX: its fields are children (traced under
``jit``/``grad``/``vmap``) except those named ``static``, which become metadata (part of the
compilation key). Unflattening bypasses ``__init__``: during transformations leaves may be
tracers, ``None`` or sentinels, which the constructors' checks must never see.

:func:`quantity` declares a physical field with its unit and sign, and :func:`check_quantities`
validates every such field of an object once, in its constructor, raising a
:class:`~jaxacrobot.spec.FieldError` that names the field. Traced values are not checked (they
were checked where their concrete value was made); arrays are checked elementwise.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from jaxacrobot.spec import FieldError

__all__ = ["pytree", "quantity", "quantities", "check_quantities", "is_traced", "is_batched", "BOUNDS"]

#: Sign constraints of :func:`quantity`: "pos" > 0, "nonneg" >= 0, "unit" in (0, 1], "any" finite.
BOUNDS = ("pos", "nonneg", "unit", "any")


def is_traced(*values) -> bool:
    """True when any leaf of ``values`` is a JAX tracer."""
    return any(isinstance(v, jax.core.Tracer) for v in jax.tree_util.tree_leaves(values))


def pytree(cls=None, *, static: tuple[str, ...] = ()):
    """Register a frozen dataclass as a pytree (decorator); ``static`` fields are metadata."""

    def register(c):
        names = [f.name for f in dataclasses.fields(c)]
        children = tuple(n for n in names if n not in static)
        meta = tuple(n for n in names if n in static)

        def flatten(obj):
            return tuple(getattr(obj, n) for n in children), tuple(getattr(obj, n) for n in meta)

        def unflatten(aux, leaves):
            obj = object.__new__(c)
            for n, v in zip(children, leaves):
                object.__setattr__(obj, n, v)
            for n, v in zip(meta, aux):
                object.__setattr__(obj, n, v)
            return obj

        jax.tree_util.register_pytree_node(c, flatten, unflatten)
        return c

    return register if cls is None else register(cls)


def quantity(default=dataclasses.MISSING, *, unit: str, bound: str = "any", doc: str = ""):
    """A physical field of a domain object: its SI unit and sign constraint.

    Args:
        default: the default value.
        unit: SI unit string (``"kg"``, ``"m^2"``, ``"1"`` for dimensionless).
        bound: one of :data:`BOUNDS`.
        doc: one line describing the field.
    """
    if bound not in BOUNDS:
        raise ValueError(f"bound: expected one of {BOUNDS}, got {bound!r}")
    return dataclasses.field(default=default, metadata={"unit": unit, "bound": bound, "doc": doc})


def quantities(cls) -> dict[str, tuple[str, str]]:
    """Field name -> ``(unit, bound)`` of the :func:`quantity` fields of ``cls``."""
    return {f.name: (f.metadata["unit"], f.metadata["bound"]) for f in dataclasses.fields(cls) if "unit" in f.metadata}


def check_quantities(obj) -> bool:
    """Validate the :func:`quantity` fields of ``obj``; returns False when any is traced.

    Raises:
        FieldError: a value that is not a real number, not finite, or outside its bound.
    """
    owner = type(obj).__name__
    for name, (unit, bound) in quantities(type(obj)).items():
        value = getattr(obj, name)
        if is_traced(value):
            return False
        arr = np.asarray(value)
        if arr.dtype.kind not in "fiu":
            raise FieldError(owner, name, f"expected a real number ({unit}), got {value!r}")
        if not np.all(np.isfinite(arr)):
            raise FieldError(owner, name, f"must be finite, got {value!r}")
        if bound == "pos" and not np.all(arr > 0):
            raise FieldError(owner, name, f"must be > 0 ({unit}), got {value!r}")
        if bound == "nonneg" and not np.all(arr >= 0):
            raise FieldError(owner, name, f"must be >= 0 ({unit}), got {value!r}")
        if bound == "unit" and not np.all((arr > 0) & (arr <= 1)):
            raise FieldError(owner, name, f"must be in (0, 1], got {value!r}")
    return True


def is_batched(obj) -> bool:
    """True when any array leaf of ``obj`` has a leading batch axis (ndim > 0)."""
    return any(np.ndim(v) for v in jax.tree_util.tree_leaves(obj))

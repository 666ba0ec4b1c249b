"""The domain objects are the config: one generic TOML loader and one writer.

Every experiment config is a tree of the frozen dataclasses the library computes with
(:class:`~jaxacrobot.model.AcrobotParams`, :class:`~jaxacrobot.roa.Criteria`, a controller
design, ...). :func:`load` maps a TOML table onto such a class by its fields and type hints,
:func:`dump` writes an object back as a TOML-ready table with every value resolved, and
:func:`to_toml` renders the document. Each object validates itself once, in its constructor;
the loader only checks types and names and reports the constructor's complaints under the
dotted key of the table they came from:

* an unknown key -> ``ConfigError("model.mm1: unknown key (allowed: I1, I2, ...)")``;
* a wrong type -> ``ConfigError("grid.q1_deg: expected a list of 3 numbers, got 7")``;
* a bad value -> ``ConfigError("model.m1: must be > 0 (kg), got -1.0")``.

Conventions the loader reads from the classes:

* ``preset = "name"`` in a table selects ``cls.__presets__["name"]`` (a factory) as the base
  object; the other keys override its fields. Factory parameters without a default are taken
  from the table (``wheeled(r)`` needs ``r``).
* A field typed as a union of dataclasses is a tagged table: ``kind = "lqr"`` picks the
  member whose ``kind`` class attribute is ``"lqr"``.
* A field typed ``tuple[X, ...]`` of a dataclass ``X`` is an array of tables (``[[baseline]]``).
* Fields with ``metadata={"config": False}`` are not part of the config.

This module imports neither JAX nor the rest of the package: a CLI can validate a config
before anything heavy loads.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import re
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Literal, Union

__all__ = ["ConfigError", "FieldError", "load", "update", "dump", "to_toml", "read_toml", "load_toml",
           "get_path", "replace_path", "replace_paths", "parse_path", "config_fields"]


class ConfigError(ValueError):
    """A bad experiment config; the message starts with the offending dotted key."""


class FieldError(ValueError):
    """A bad field of a domain object, raised by its constructor.

    Attributes:
        owner: the class name (``"AcrobotParams"``), or ``""``.
        path: the field, dotted for nested fields (``"m1"``, ``"controller.kind"``).
        message: what is wrong, with the value.
    """

    def __init__(self, owner: str, path: str, message: str):
        self.owner, self.path, self.message = owner, path, message
        super().__init__(f"{owner}.{path}: {message}" if owner else f"{path}: {message}")


# ------------------------------------------------------------------------------ reflection


def config_fields(cls) -> list[dataclasses.Field]:
    """The dataclass fields of ``cls`` that belong to the config."""
    return [f for f in dataclasses.fields(cls) if f.metadata.get("config", True)]


def _hints(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _is_union(tp) -> bool:
    return typing.get_origin(tp) in (Union, types.UnionType)


def _strip_optional(tp):
    """``X | None`` -> ``(X, True)``; anything else -> ``(tp, False)``."""
    if _is_union(tp):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        optional = len(args) < len(typing.get_args(tp))
        if len(args) == 1:
            return args[0], optional
        return Union[tuple(args)], optional
    return tp, False


def _tag(cls) -> str | None:
    """The ``kind`` class attribute of a tagged-union member (not a field named ``kind``)."""
    if not dataclasses.is_dataclass(cls) or "kind" in {f.name for f in dataclasses.fields(cls)}:
        return None
    kind = getattr(cls, "kind", None)
    return kind if isinstance(kind, str) else None


def _union_members(tp) -> list[type] | None:
    """The dataclass members of a tagged union, or None when ``tp`` is not one."""
    if not _is_union(tp):
        return None
    args = typing.get_args(tp)
    if all(_tag(a) is not None for a in args):
        return list(args)
    return None


def _describe(tp) -> str:
    tp, _ = _strip_optional(tp)
    origin = typing.get_origin(tp)
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_plural(args[0])}"
        return f"a list of {len(args)} {_plural(args[0])}"
    if dataclasses.is_dataclass(tp) or _union_members(tp) or origin is dict:
        return "a table"
    return str(tp)


def _plural(tp) -> str:
    if tp is float:
        return "numbers"
    if tp is int:
        return "integers"
    if tp is str:
        return "strings"
    if typing.get_origin(tp) is tuple:
        return "lists"
    return "tables"


# ------------------------------------------------------------------------------ values


def _convert(tp, value, key: str, base=dataclasses.MISSING, presets=None):
    """TOML value -> the field's Python value (type and shape checks only)."""
    inner, optional = _strip_optional(tp)
    tp = inner
    origin = typing.get_origin(tp)
    members = _union_members(tp)
    if members is not None:
        return _load_tagged(members, value, key, base)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a table, got {value!r}")
        kind = _tag(tp)
        if kind is not None and "kind" in value:  # a union member named alone
            if value["kind"] != kind:
                raise ConfigError(f"{key}.kind: expected {kind!r}, got {value['kind']!r}")
            value = {k: v for k, v in value.items() if k != "kind"}
        if presets and "preset" in value:
            return load(tp, value, key, presets=presets)
        if base is not dataclasses.MISSING and base is not None and type(base) is tp:
            return update(base, value, key)
        return load(tp, value, key, presets=presets)
    if origin is dict:
        kt, vt = typing.get_args(tp)
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a table, got {value!r}")
        return {_convert(kt, k, key): _convert(vt, v, f"{key}.{k}") for k, v in value.items()}
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{key}: must be finite, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return int(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    if origin is Literal:
        choices = typing.get_args(tp)
        if isinstance(value, bool) or value not in choices:
            raise ConfigError(f"{key}: expected one of {', '.join(repr(c) for c in choices)}, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list):
            raise ConfigError(f"{key}: expected {_describe(tp)}, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            item_types = [args[0]] * len(value)
        else:
            if len(value) != len(args):
                raise ConfigError(f"{key}: expected {_describe(tp)}, got {len(value)}")
            item_types = list(args)
        return tuple(_convert(t, v, f"{key}[{i}]") for i, (t, v) in enumerate(zip(item_types, value)))
    if _is_union(tp):  # e.g. tuple[float, ...] | tuple[tuple[float, ...], ...]
        errors = []
        for alt in typing.get_args(tp):
            try:
                return _convert(alt, value, key)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(f"{key}: expected " + " or ".join(_describe(a) for a in typing.get_args(tp))
                          + f", got {value!r}")
    raise TypeError(f"{key}: the loader does not know the type {tp!r}")


def _load_tagged(members: list[type], value, key: str, base):
    if not isinstance(value, dict):
        raise ConfigError(f"{key}: expected a table, got {value!r}")
    kinds = {m.kind: m for m in members}
    if "kind" not in value:
        if base is not dataclasses.MISSING and base is not None and type(base) in members:
            return update(base, value, key)
        raise ConfigError(f"{key}.kind: missing (one of {', '.join(repr(k) for k in kinds)})")
    kind = value["kind"]
    if kind not in kinds:
        raise ConfigError(f"{key}.kind: expected one of {', '.join(repr(k) for k in kinds)}, got {kind!r}")
    rest = {k: v for k, v in value.items() if k != "kind"}
    if base is not dataclasses.MISSING and type(base) is kinds[kind]:
        return update(base, rest, key)
    return load(kinds[kind], rest, key)


def _construct(make, key: str):
    """Call a constructor; its FieldError / ValueError becomes a ConfigError under ``key``."""
    try:
        return make()
    except ConfigError:
        raise
    except FieldError as err:
        raise ConfigError(f"{_join(key, err.path)}: {err.message}") from None
    except (ValueError, TypeError) as err:
        raise ConfigError(f"{key or 'config'}: {err}") from None


def _join(key: str, path: str) -> str:
    return f"{key}.{path}" if key else path


def _check_keys(cls, table: dict, key: str, extra=()) -> dict[str, dataclasses.Field]:
    fields = {f.name: f for f in config_fields(cls)}
    allowed = [*fields, *extra]
    for k in table:
        if k not in allowed:
            raise ConfigError(f"{_join(key, k)}: unknown key (allowed: {', '.join(sorted(allowed))})")
    return fields


def load(cls, table: dict, key: str = "", presets: dict | None = None):
    """Build ``cls`` from a TOML table.

    Args:
        cls: a dataclass (or a tagged union of dataclasses).
        table: the parsed TOML table.
        key: the table's dotted key, for messages (``""`` for the document).
        presets: factories a ``preset`` key may name (default ``cls.__presets__``; a field's
            ``metadata={"presets": ...}`` supplies them for that field).

    Raises:
        ConfigError: the first bad key or value, named by its dotted key.
    """
    members = _union_members(cls)
    if members is not None:
        return _load_tagged(members, table, key, dataclasses.MISSING)
    if not isinstance(table, dict):
        raise ConfigError(f"{key}: expected a table, got {table!r}")
    presets = presets or getattr(cls, "__presets__", None)
    if presets and "preset" in table:
        name = table["preset"]
        if name not in presets:
            raise ConfigError(f"{_join(key, 'preset')}: expected one of {', '.join(repr(p) for p in presets)}, "
                              f"got {name!r}")
        factory = presets[name]
        required = [p.name for p in inspect.signature(factory).parameters.values()
                    if p.default is inspect.Parameter.empty and p.kind is p.POSITIONAL_OR_KEYWORD]
        hints = _hints(cls)
        args = {}
        for r in required:
            if r not in table:
                raise ConfigError(f"{_join(key, r)}: the {name} preset needs {r}")
            args[r] = _convert(hints[r], table[r], _join(key, r))
        _check_keys(cls, table, key, extra=("preset",))
        base = _construct(lambda: factory(**args), key)
        return update(base, {k: v for k, v in table.items() if k not in ("preset", *required)}, key)
    fields = _check_keys(cls, table, key)
    hints = _hints(cls)
    values = {}
    for name, f in fields.items():
        if name in table:
            default = f.default if f.default is not dataclasses.MISSING else dataclasses.MISSING
            values[name] = _convert(hints[name], table[name], _join(key, name), default, f.metadata.get("presets"))
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{_join(key, name)}: required ({_describe(hints[name])})")
    return _construct(lambda: cls(**values), key)


def update(obj, table: dict, key: str = ""):
    """``obj`` with the fields of a TOML table overriding its own (nested tables recursively)."""
    if not isinstance(table, dict):
        raise ConfigError(f"{key}: expected a table, got {table!r}")
    cls = type(obj)
    fields = _check_keys(cls, table, key)
    hints = _hints(cls)
    changes = {name: _convert(hints[name], value, _join(key, name), getattr(obj, name),
                              fields[name].metadata.get("presets"))
               for name, value in table.items() if name in fields}
    if not changes:
        return obj
    return _construct(lambda: dataclasses.replace(obj, **changes), key)


# ------------------------------------------------------------------------------ writing


def dump(obj) -> dict:
    """A dataclass as a TOML-ready table: every config field resolved, None left out."""
    out = {}
    if _tag(type(obj)) is not None:
        out["kind"] = type(obj).kind
    for f in config_fields(type(obj)):
        v = _plain(getattr(obj, f.name))
        if v is not None:
            out[f.name] = v
    return out


def _plain(v):
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return dump(v)
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        if v and all(dataclasses.is_dataclass(x) for x in v):
            return [dump(x) for x in v]
        return [_plain(x) for x in v]
    if isinstance(v, bool) or isinstance(v, str) or v is None:
        return v
    if isinstance(v, int):
        return int(v)
    try:
        return float(v)
    except (TypeError, ValueError):
        raise TypeError(f"cannot write {v!r} to a config") from None


def _toml_value(v) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {v!r} as TOML")


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else _toml_value(k)


def _is_table_list(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def to_toml(doc: dict, header: str = "") -> str:
    """A (nested) table as TOML text: scalars first, then sub-tables and arrays of tables."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]

    def emit(table: dict, prefix: str):
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict) and not _is_table_list(v)}
        if prefix and (scalars or not any(isinstance(v, dict) or _is_table_list(v) for v in table.values())):
            lines.append("")
            lines.append(f"[{prefix}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in scalars.items())
        for k, v in table.items():
            sub = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                emit(v, sub)
            elif _is_table_list(v):
                for item in v:
                    lines.append("")
                    lines.append(f"[[{sub}]]")
                    lines.extend(f"{kk} = {_toml_value(vv)}" for kk, vv in item.items())

    emit(doc, "")
    return "\n".join(lines).lstrip("\n") + "\n"


def read_toml(path) -> dict:
    """Read a TOML file; unreadable files and bad TOML raise :class:`ConfigError`."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read ({err.strerror})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: invalid TOML ({err})") from None


def load_toml(cls, path, overrides: tuple[str, ...] = ()):
    """Read a TOML file into ``cls``, with ``KEY=VALUE`` overrides (TOML values) applied first."""
    doc = read_toml(path)
    for item in overrides:
        set_key(doc, item)
    return load(cls, doc)


def set_key(doc: dict, item: str) -> None:
    """Apply one ``dotted.key=value`` override (the value in TOML syntax) to a parsed document."""
    if "=" not in item:
        raise ConfigError(f"--set {item}: expected KEY=VALUE")
    key, text = (s.strip() for s in item.split("=", 1))
    if not re.fullmatch(r"[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*", key):
        raise ConfigError(f"--set {item}: {key!r} is not a dotted key")
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text  # a bare word: a string
    *parents, last = key.split(".")
    table = doc
    for i, p in enumerate(parents):
        nxt = table.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ConfigError(f"--set {item}: {'.'.join(parents[:i + 1])} is not a table")
        table = nxt
    table[last] = value


# ------------------------------------------------------------------------------ paths


_PATH_PART = re.compile(r"([A-Za-z_]\w*)((?:\[\d+\])*)")


def parse_path(path: str) -> tuple:
    """``"controller.Q[2]"`` -> ``("controller", "Q", 2)``.

    Raises:
        ValueError: naming the path when it is not dotted names with optional ``[index]``.
    """
    parts = []
    for chunk in path.split("."):
        m = _PATH_PART.fullmatch(chunk)
        if m is None:
            raise ValueError(f"path {path!r}: expected dotted field names with optional [index], e.g. model.r, "
                             "controller.Q[0]")
        parts.append(m.group(1))
        parts.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return tuple(parts)


def get_path(obj, path: str | tuple):
    """The value at a field path of nested dataclasses and tuples."""
    parts = parse_path(path) if isinstance(path, str) else path
    v = obj
    for p in parts:
        try:
            v = v[p] if isinstance(p, int) else getattr(v, p)
        except (AttributeError, IndexError, TypeError):
            raise ValueError(f"path {_fmt(parts)}: {type(v).__name__} has no {'index' if isinstance(p, int) else 'field'} "
                             f"{p!r}") from None
    return v


def replace_path(obj, path: str | tuple, value):
    """``obj`` with the value at ``path`` replaced, rebuilt with ``dataclasses.replace`` on the way up.

    Works with traced values: the constructors skip their checks on tracers.
    """
    parts = parse_path(path) if isinstance(path, str) else path
    if not parts:
        return value
    head, rest = parts[0], parts[1:]
    child = get_path(obj, (head,))
    new = replace_path(child, rest, value)
    if isinstance(head, int):
        items = list(obj)
        items[head] = new
        return type(obj)(items)
    return dataclasses.replace(obj, **{head: new})


def replace_paths(obj, items):
    """``obj`` with every ``(path, value)`` of ``items`` (pairs or a dict) replaced, each object
    on the way rebuilt once.

    :func:`replace_path` one path at a time rebuilds (and so re-validates) every object on the
    way up after each change; a check that ties several fields together (a cylinder linkage
    whose stroke must span its working range) can fail in between although the final object is
    valid. Here the changes are grouped by object, so each constructor sees all of its new
    fields at once. Items apply in order (a later one wins for the same path).
    """
    groups: dict = {}
    for path, value in (items.items() if isinstance(items, dict) else items):
        parts = parse_path(path) if isinstance(path, str) else tuple(path)
        if not parts:  # the whole object
            obj, groups = value, {}
            continue
        groups.setdefault(parts[0], []).append((parts[1:], value))
    if not groups:
        return obj
    new = {}
    for head, subs in groups.items():
        cur, pending = get_path(obj, (head,)), []
        for rest, value in subs:
            if rest:
                pending.append((rest, value))
            else:
                cur, pending = value, []
        new[head] = replace_paths(cur, pending) if pending else cur
    if isinstance(next(iter(new)), int):
        seq = list(obj)
        for i, v in new.items():
            seq[i] = v
        return type(obj)(seq)
    return dataclasses.replace(obj, **new)


def _fmt(parts) -> str:
    out = ""
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else p)
    return out

"""Typed, frozen records of JSON documents: one declaration for the writer, the reader and the docs.

A section of an artefact is a frozen dataclass that derives from :class:`Record`; each field is
the JSON key of the same name, declared with :func:`key` (a description with units, and the
bounds the reader enforces). From that one declaration:

* ``record.to_dict()`` gives the JSON object (writers build records and call it);
* ``Cls.parse(reader, obj, key)`` (or ``Cls.from_dict(obj)``) validates a parsed JSON object and
  builds the record, raising :class:`chairpilot.runtime.errors.ArtefactError` that names the file and the
  key path (``discrete.v.a[0]``); a record's :meth:`Record.check` adds the checks that involve
  several fields;
* :func:`schema_rows` lists every key with its type and description (the documentation table).

Field types understood: ``float``, ``int``, ``bool``, ``str``, ``np.ndarray``,
:class:`chairpilot.runtime.lti.TransferFunction` (``{num, den}``), a :class:`Record` subclass,
``tuple[T, ...]`` (a JSON list), fixed ``tuple[T, T]``, ``Mapping[str, T]`` (a JSON object with
free names), ``Any`` (free-form JSON, kept read-only) and ``T | None``.

* A field declared ``key(..., optional=True)`` may be absent: it is None then, and ``to_dict``
  leaves it out. A field typed ``T | None`` without ``optional`` is a key that must be present
  and may be null. A field with a ``default`` takes it when the key is absent.
* A record with a field named ``extras`` (type :data:`JsonMap`) keeps the keys it does not
  declare there, unchanged (documented free-form details); any other record refuses a key it
  does not declare, naming it (a misspelt key never silently becomes a default).

Free-form JSON is frozen on reading (objects become read-only mappings, lists tuples) and thawed
by ``to_dict``; numbers the schema types as float are floats, and transfer functions are kept in
their normalised form (monic denominator), so a document the toolbox wrote reads back equal.

Example
-------
>>> from dataclasses import dataclass
>>> @dataclass(frozen=True)
... class Gains(Record):
...     kp: float = key("proportional gain", lo=0.0)
...     ki: float = key("integral gain [1/s]", lo=0.0)
>>> Gains.from_dict({"kp": 2, "ki": 0.5}).to_dict()
{'kp': 2.0, 'ki': 0.5}
>>> Gains.from_dict({"kp": -1, "ki": 0.5}, source="g.json", key="pid.v")
Traceback (most recent call last):
    ...
chairpilot.runtime.errors.ArtefactError: g.json: pid.v.kp: -1.0 is out of bounds [0.0, inf]
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Self, Union, get_args, get_origin

import numpy as np

from .errors import ArtefactError
from .lti import TransferFunction

__all__ = ["JsonMap", "EMPTY", "Reader", "Record", "Spec", "SchemaRow", "key", "free_form",
           "freeze_json", "thaw_json", "schema_rows", "schema_markdown"]

#: a read-only JSON object (free-form details of a section)
JsonMap = Mapping[str, Any]
#: the empty read-only JSON object
EMPTY: JsonMap = types.MappingProxyType({})

_NONE_TYPE = type(None)


def freeze_json(x: Any) -> Any:
    """A read-only copy of a JSON value: objects as mappings, lists as tuples."""
    if isinstance(x, Mapping):
        return types.MappingProxyType({str(k): freeze_json(v) for k, v in x.items()})
    if isinstance(x, (list, tuple)):
        return tuple(freeze_json(v) for v in x)
    return x


def thaw_json(x: Any) -> Any:
    """Plain JSON data (dict, list, str, float, int, bool, None) from records and frozen JSON."""
    if isinstance(x, Record):
        return x.to_dict()
    if isinstance(x, TransferFunction):
        return {"num": [float(c) for c in x.num], "den": [float(c) for c in x.den]}
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Mapping):
        return {str(k): thaw_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [thaw_json(v) for v in x]
    if isinstance(x, bool) or x is None or isinstance(x, (str, int)):
        return x
    if isinstance(x, float):
        return float(x)
    raise TypeError(f"{type(x).__name__} is not JSON data")


# --------------------------------------------------------------------------- checked reading

class Reader:
    """Typed accessors that raise :class:`ArtefactError` naming the file and the key path."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, msg: str) -> ArtefactError:
        """The error to raise for ``key`` (one line: ``source: key: msg``)."""
        return ArtefactError(f"{self.source}: {key or '<top level>'}: {msg}")

    def obj(self, d: Any, key: str) -> dict:
        if not isinstance(d, Mapping):
            raise self.fail(key, f"must be an object, got {type(d).__name__}")
        return dict(d)

    def num(self, x: Any, key: str, *, lo: float = -math.inf, hi: float = math.inf,
            lo_open: bool = False) -> float:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise self.fail(key, f"must be a number, got {type(x).__name__}")
        x = float(x)
        if not math.isfinite(x):
            raise self.fail(key, f"must be finite, got {x!r}")
        if (x <= lo if lo_open else x < lo) or x > hi:
            raise self.fail(key, f"{x!r} is out of bounds {'(' if lo_open else '['}{lo}, {hi}]")
        return x

    def integer(self, x: Any, key: str, *, lo: float = -math.inf, hi: float = math.inf) -> int:
        if isinstance(x, bool) or not isinstance(x, int):
            raise self.fail(key, f"must be a whole number, got {x!r}")
        if not lo <= x <= hi:
            raise self.fail(key, f"{x!r} is out of bounds [{lo:g}, {hi:g}]")
        return int(x)

    def boolean(self, x: Any, key: str) -> bool:
        if not isinstance(x, bool):
            raise self.fail(key, f"must be true or false, got {x!r}")
        return x

    def string(self, x: Any, key: str, *, choices: tuple = ()) -> str:
        if not isinstance(x, str):
            raise self.fail(key, f"must be a string, got {type(x).__name__}")
        if choices and x not in choices:
            raise self.fail(key, f"unknown {x!r} (expected one of {', '.join(map(str, choices))})")
        return x

    def array(self, x: Any, key: str, shape: tuple[int, ...] | None = None, *,
              ndim: int | None = None, bound: float = 1e12) -> np.ndarray:
        """A read-only float array of finite values within ``+-bound``."""
        try:
            a = np.array(x, dtype=float)
        except (TypeError, ValueError):
            raise self.fail(key, "must be a (nested) list of numbers") from None
        if a.dtype == object or not isinstance(x, (list, tuple, np.ndarray)):
            raise self.fail(key, "must be a (nested) list of numbers")
        if ndim is not None and a.ndim != ndim:
            raise self.fail(key, f"must have {ndim} dimension(s), got shape {list(a.shape)}")
        if shape is not None and a.shape != shape:
            raise self.fail(key, f"must have shape {list(shape)}, got {list(a.shape)}")
        if not np.all(np.isfinite(a)):
            raise self.fail(key, "contains NaN or Inf")
        if a.size and np.max(np.abs(a)) > bound:
            raise self.fail(key, f"has a value beyond +-{bound:g}")
        a.setflags(write=False)
        return a

    def tf(self, x: Any, key: str) -> TransferFunction:
        """A proper transfer function ``{num, den}`` (normalised: monic denominator)."""
        d = self.obj(x, key)
        for k in d:
            if k not in ("num", "den"):
                raise self.fail(f"{key}.{k}", "unknown key (expected num, den)")
        for k in ("num", "den"):
            if k not in d:
                raise self.fail(f"{key}.{k}", "missing")
        num = self.array(d["num"], key + ".num", ndim=1)
        den = self.array(d["den"], key + ".den", ndim=1)
        if num.size == 0 or den.size == 0 or not np.any(den != 0):
            raise self.fail(key, "needs a non-empty num and a non-zero den")
        g = TransferFunction.from_coeffs(num, den)
        if not g.is_proper:
            raise self.fail(key, "is improper")
        return g


# --------------------------------------------------------------------------- declarations

@dataclass(frozen=True)
class Spec:
    """How one key is documented and checked (see :func:`key`)."""

    doc: str
    optional: bool = False
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    choices: tuple = ()
    shape: tuple[int, ...] | None = None
    ndim: int | None = None
    bound: float = 1e12
    dims: str = ""
    entry: str = "name"


def key(doc: str, *, optional: bool = False, default: Any = dataclasses.MISSING,
        default_factory: Any = dataclasses.MISSING, lo: float = -math.inf,
        hi: float = math.inf, lo_open: bool = False, choices: tuple = (),
        shape: tuple[int, ...] | None = None, ndim: int | None = None, bound: float = 1e12,
        dims: str = "", entry: str = "name") -> Any:
    """Declare a record field as a JSON key.

    Parameters
    ----------
    doc : str
        what the key holds, with units in brackets.
    optional : bool
        the key may be absent (the field is None then and is not written).
    default, default_factory :
        the value when the key is absent (it is written back).
    lo, hi, lo_open :
        bounds of a number (each element of a list or object of numbers).
    choices : tuple
        the allowed values of a string (or integer).
    shape, ndim, bound :
        the shape, number of dimensions and largest magnitude of an array.
    dims : str
        the shape as documented (``"(H, 3)"``) when the record checks it itself.
    entry : str
        what the names of a ``Mapping[str, ...]`` are (documentation).
    """
    spec = Spec(doc, optional, lo, hi, lo_open, tuple(choices), shape, ndim, bound, dims, entry)
    if optional:
        default = None
    return dataclasses.field(default=default, default_factory=default_factory,
                             metadata={"schema": spec})


def free_form(doc: str) -> Any:
    """Declare the ``extras`` field of a record: the keys it does not declare, kept as read."""
    return key(doc, default_factory=lambda: EMPTY)


_FIELDS: dict[type, tuple[tuple[str, Spec, Any, bool], ...]] = {}


def _fields(cls: type) -> tuple[tuple[str, Spec, Any, bool], ...]:
    """(name, spec, resolved type, has default) of every JSON field of a record class."""
    if cls not in _FIELDS:
        hints = typing.get_type_hints(cls)
        out = []
        for f in dataclasses.fields(cls):
            spec = f.metadata.get("schema")
            if spec is None:
                continue  # not part of the document (e.g. the file a record was read from)
            has_default = (f.default is not dataclasses.MISSING
                           or f.default_factory is not dataclasses.MISSING)
            out.append((f.name, spec, hints[f.name], has_default))
        _FIELDS[cls] = tuple(out)
    return _FIELDS[cls]


def _join(key: str, name: str) -> str:
    return f"{key}.{name}" if key else name


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    """(T, nullable) of ``T | None``; (tp, False) otherwise."""
    if get_origin(tp) in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not _NONE_TYPE]
        if len(args) == 1:
            return args[0], len(args) < len(get_args(tp))
    return tp, False


def _is_record(tp: Any) -> bool:
    return inspect.isclass(tp) and issubclass(tp, Record)


def _parse_int(r: Reader, x: Any, key: str, spec: Spec) -> int:
    v = r.integer(x, key, lo=spec.lo, hi=spec.hi)
    if spec.choices and v not in spec.choices:
        raise r.fail(key, f"must be {' or '.join(map(str, spec.choices))}, got {v!r}")
    return v


#: the readers of the leaf types: (reader, value, key, spec) -> value
_LEAVES: dict[Any, Any] = {
    Any: lambda r, x, key, spec: freeze_json(x),
    float: lambda r, x, key, spec: r.num(x, key, lo=spec.lo, hi=spec.hi, lo_open=spec.lo_open),
    bool: lambda r, x, key, spec: r.boolean(x, key),
    int: _parse_int,
    str: lambda r, x, key, spec: r.string(x, key, choices=spec.choices),
    np.ndarray: lambda r, x, key, spec: r.array(x, key, spec.shape, ndim=spec.ndim,
                                                bound=spec.bound),
    TransferFunction: lambda r, x, key, spec: r.tf(x, key),
}


def _parse_value(tp: Any, r: Reader, x: Any, key: str, spec: Spec) -> Any:
    tp, nullable = _unwrap_optional(tp)
    if nullable and x is None:
        return None
    if tp in _LEAVES:
        return _LEAVES[tp](r, x, key, spec)
    if _is_record(tp):
        return tp.parse(r, x, key)
    origin, args = get_origin(tp), get_args(tp)
    if origin is tuple:
        return _parse_tuple(args, r, x, key, spec)
    if origin is Mapping:
        d = r.obj(x, key)
        return types.MappingProxyType({k: _parse_value(args[1], r, v, _join(key, k), spec)
                                       for k, v in d.items()})
    raise TypeError(f"unsupported schema type {tp!r} at {key}")


def _parse_tuple(args: tuple, r: Reader, x: Any, key: str, spec: Spec) -> tuple:
    """A JSON list as ``tuple[T, ...]`` (any length) or ``tuple[T1, T2]`` (that length)."""
    if not isinstance(x, (list, tuple)):
        raise r.fail(key, f"must be a list, got {type(x).__name__}")
    if len(args) == 2 and args[1] is Ellipsis:
        item_types = [args[0]] * len(x)
    elif len(x) != len(args):
        raise r.fail(key, f"must have {len(args)} values, got {len(x)}")
    else:
        item_types = list(args)
    return tuple(_parse_value(t, r, v, f"{key}[{i}]", spec)
                 for i, (t, v) in enumerate(zip(item_types, x)))


class Record:
    """Base of the frozen dataclasses that are sections of a JSON document (module docstring)."""

    #: the keys of free-form details are collected in the field of this name, if declared
    EXTRAS: ClassVar[str] = "extras"

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of this record (plain dict, lists, floats; optional keys omitted)."""
        out: dict[str, Any] = {}
        extras: JsonMap = EMPTY
        for name, spec, _tp, _d in _fields(type(self)):
            value = getattr(self, name)
            if name == self.EXTRAS:
                extras = value
            elif not (spec.optional and value is None):
                out[name] = thaw_json(value)
        for k, v in extras.items():
            if k in out:
                raise ValueError(f"{type(self).__name__}: free-form key {k!r} collides with a "
                                 "declared key")
            out[k] = thaw_json(v)
        return out

    @classmethod
    def parse(cls, r: Reader, obj: Any, key: str = "", **context: Any) -> Self:
        """Validate the JSON object ``obj`` found at ``key`` and build the record.

        ``context`` gives the fields that are not part of the document (e.g. ``source``).
        """
        d = r.obj(obj, key)
        fields = _fields(cls)
        declared = [name for name, *_ in fields if name != cls.EXTRAS]
        free = [k for k in d if k not in declared]
        has_extras = any(name == cls.EXTRAS for name, *_ in fields)
        if free and not has_extras:
            raise r.fail(_join(key, free[0]), f"unknown key (expected one of "
                                              f"{', '.join(declared)})")
        values: dict[str, Any] = {}
        for name, spec, tp, has_default in fields:
            if name == cls.EXTRAS:
                values[name] = freeze_json({k: d[k] for k in free})
            elif name in d:
                values[name] = _parse_value(tp, r, d[name], _join(key, name), spec)
            elif not (spec.optional or has_default):
                raise r.fail(_join(key, name), "missing")
        record = cls(**values, **context)
        record.check(r, key)
        return record

    @classmethod
    def from_dict(cls, obj: Any, *, source: str = "<document>", key: str = "",
                  **context: Any) -> Self:
        """:meth:`parse` with a :class:`Reader` for ``source``."""
        return cls.parse(Reader(source), obj, key, **context)

    def check(self, r: Reader, key: str) -> None:
        """Checks that involve several fields (raise ``r.fail(key, msg)``); none by default."""


# --------------------------------------------------------------------------- documentation

@dataclass(frozen=True)
class SchemaRow:
    """One documented key: its path (``decoupled.p22``), type, whether it is required, what."""

    key: str
    type: str
    required: str
    doc: str


def _range_text(spec: Spec) -> str:
    if spec.lo == -math.inf and spec.hi == math.inf:
        return ""
    if spec.hi == math.inf:
        return f" {'>' if spec.lo_open else '>='} {spec.lo:g}"
    if spec.lo == -math.inf:
        return f" <= {spec.hi:g}"
    return f" in {'(' if spec.lo_open else '['}{spec.lo:g}, {spec.hi:g}]"


def _array_text(spec: Spec) -> str:
    dims = spec.dims or (f"({', '.join(map(str, spec.shape))})" if spec.shape else
                         f"{spec.ndim}-d" if spec.ndim else "")
    return f"array {dims}".rstrip()


def _choices_text(spec: Spec, default: str) -> str:
    return default if not spec.choices else (
        "one of " + ", ".join(map(str, spec.choices)))


#: documentation of the leaf types: spec -> text
_LEAF_TEXT: dict[Any, Any] = {
    Any: lambda spec: "any JSON",
    float: lambda spec: "number" + _range_text(spec),
    bool: lambda spec: "boolean",
    int: lambda spec: _choices_text(spec, "integer" + _range_text(spec)),
    str: lambda spec: _choices_text(spec, "string"),
    np.ndarray: _array_text,
    TransferFunction: lambda spec: "{num, den} in s",
}


def _type_text(tp: Any, spec: Spec) -> str:
    tp, nullable = _unwrap_optional(tp)
    null = " or null" if nullable and not spec.optional else ""
    origin, args = get_origin(tp), get_args(tp)
    if tp in _LEAF_TEXT:
        text = _LEAF_TEXT[tp](spec)
    elif _is_record(tp):
        text = "object"
    elif origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        text = f"list of {_plural(args[0], spec)}"
    elif origin is tuple:
        text = "[" + ", ".join(_type_text(a, spec) for a in args) + "]"
    elif origin is Mapping:
        text = f"object of {_plural(args[1], spec)}"
    else:
        text = str(tp)
    return text + null


def _plural(tp: Any, spec: Spec) -> str:
    if _is_record(tp):
        return "objects"
    if tp is Any:
        return "JSON values"
    text = _type_text(tp, spec)
    if text.startswith("["):
        return text
    head, _, rest = text.partition(" ")
    return head + "s" + (" " + rest if rest else "")


def _required_text(spec: Spec, has_default: bool, default: Any) -> str:
    if spec.optional:
        return "no"
    if has_default:
        return f"no (default {default})" if default is not dataclasses.MISSING else "no"
    return "yes"


def _nested(tp: Any, path: str, spec: Spec) -> tuple[type, str] | None:
    """(record class, key path of its keys) of a field holding records, else None."""
    inner, _ = _unwrap_optional(tp)
    origin, args = get_origin(inner), get_args(inner)
    if _is_record(inner):
        return inner, path
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis and _is_record(args[0]):
        return args[0], path + "[]"
    if origin is Mapping and _is_record(args[1]):
        return args[1], f"{path}.<{spec.entry}>"
    return None


def schema_rows(cls: type, prefix: str = "", *, _seen: dict | None = None) -> list[SchemaRow]:
    """Every key of the record class ``cls`` and of its nested records, depth first.

    A record class met again in another section is not expanded again: its row says which keys
    it has the layout of (``object, as plant``); siblings (``discrete.v``, ``discrete.w``) are
    both written out.
    """
    seen: dict[type, tuple[str, str]] = {} if _seen is None else _seen  # -> (keys, parent)
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    rows: list[SchemaRow] = []
    for name, spec, tp, has_default in _fields(cls):
        if name == Record.EXTRAS:
            rows.append(SchemaRow(_join(prefix, "<other>"), "any JSON", "no", spec.doc))
            continue
        path = _join(prefix, name)
        text = _type_text(tp, spec)
        nested = _nested(tp, path, spec)
        first = seen.get(nested[0]) if nested is not None else None
        if first is not None and first[1] != prefix:  # documented in another section
            text += f", as {first[0]}"
        rows.append(SchemaRow(path, text, _required_text(spec, has_default, defaults[name]),
                              spec.doc))
        if nested is not None and (first is None or first[1] == prefix):
            seen.setdefault(nested[0], (nested[1], prefix))
            rows += schema_rows(nested[0], nested[1], _seen=seen)
    return rows


def schema_markdown(rows: list[SchemaRow]) -> str:
    """``rows`` as a Markdown table (key, type, required, description)."""
    lines = ["| key | type | required | description |", "|---|---|---|---|"]
    for row in rows:
        cells = (f"`{row.key}`", row.type, row.required, row.doc)
        lines.append("| " + " | ".join(c.replace("|", "/") for c in cells) + " |")
    return "\n".join(lines)

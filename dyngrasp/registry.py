"""Name -> component registries with typed option dataclasses.

Detectors, policies (and, with the closed loop, trackers, selectors and controllers) register a name, an
options dataclass and a factory. ``Registry.options(name, mapping)`` turns user input (a dict from the
command line or a config file) into that dataclass, checking every value against the field's type and its
``metadata`` (``range=(lo, hi)``, ``choices=(...)``); ``Registry.make`` builds the component. Nothing is
imported until a component is made, so listing names stays light (no torch).

    @dataclass(frozen=True)
    class FooOptions:
        speed: float = field(default=0.1, metadata={"range": (0.0, 1.0), "help": "m/s"})

    FOOS = Registry("foo")
    FOOS.register("foo", FooOptions, "mypkg.foo:Foo")
    foo = FOOS.make("foo", {"speed": 0.2})       # Foo(FooOptions(speed=0.2)) unless a builder is given

A result records :func:`resolved_config` of what it ran: the options as given plus what the component chose
(``resolved()``: the backend ``auto`` picked, a checkpoint's hash, ...).
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import types
import typing
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, fields, is_dataclass
from typing import Any, Generic, Literal, TypeVar, Union

__all__ = ["Registry", "Entry", "OptionError", "NoOptions", "parse_options", "resolved_config", "options_help"]

T = TypeVar("T")


class OptionError(ValueError):
    """An unknown name, an unknown option or a bad option value."""


@dataclass(frozen=True)
class NoOptions:
    """A component without options."""


@dataclass(frozen=True)
class Entry:
    """One registered component: ``name``, its ``options`` dataclass, the ``factory`` ("module:attr" or a
    callable, imported on first use) and free-form ``meta`` (e.g. ``privileged=True``)."""

    name: str
    options: type
    factory: str | Callable[..., Any]
    doc: str = ""
    meta: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def load(self) -> Callable[..., Any]:
        """The factory itself (imports its module for a "module:attr" string)."""
        if callable(self.factory):
            return self.factory
        mod, _, attr = self.factory.partition(":")
        return getattr(importlib.import_module(mod), attr)


class Registry(Generic[T]):
    """Components of one ``kind`` ("detector", "policy", ...) by name."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._entries: dict[str, Entry] = {}

    def register(self, name: str, options: type = NoOptions, factory: str | Callable[..., Any] | None = None,
                 doc: str = "", **meta: Any) -> Entry:
        """Add ``name``; raises ``ValueError`` when it is taken or ``options`` is not a dataclass."""
        if name in self._entries:
            raise ValueError(f"{self.kind} {name!r} is already registered")
        if not (isinstance(options, type) and is_dataclass(options)):
            raise TypeError(f"options of {self.kind} {name!r} must be a dataclass type, got {options!r}")
        if factory is None:
            raise TypeError(f"{self.kind} {name!r} needs a factory")
        e = Entry(name, options, factory, doc, dict(meta))
        self._entries[name] = e
        return e

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def names(self, **meta: Any) -> tuple[str, ...]:
        """Registered names, optionally only those whose ``meta`` matches (``names(privileged=False)``)."""
        return tuple(n for n, e in self._entries.items()
                     if all(e.meta.get(k, False) == v for k, v in meta.items()))

    def entry(self, name: str) -> Entry:
        """The entry of ``name``; an unknown name raises :class:`OptionError` listing the valid ones."""
        try:
            return self._entries[name]
        except KeyError:
            raise OptionError(f"unknown {self.kind} {name!r}; valid {self.kind}s: {', '.join(self._entries)}") \
                from None

    def options(self, name: str, given: Mapping[str, Any] | Any | None = None) -> Any:
        """The options dataclass of ``name`` built from ``given`` (a mapping or an instance), checked."""
        return parse_options(self.entry(name).options, given, f"{self.kind} {name!r}")

    def make(self, name: str, given: Mapping[str, Any] | Any | None = None, **context: Any) -> T:
        """Build ``name``: its factory is called as ``factory(options, **context)``."""
        opts = self.options(name, given)
        return self.entry(name).load()(opts, **context)


# ---------------------------------------------------------------------- option parsing
def _type_ok(value: Any, tp: Any) -> tuple[bool, Any]:
    """Whether ``value`` fits the annotation ``tp``; returns (ok, the value converted: int -> float, list ->
    tuple)."""
    if tp is Any:
        return True, value
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        for arg in typing.get_args(tp):
            ok, v = _type_ok(value, arg)
            if ok:
                return True, v
        return False, value
    if origin is Literal:
        return value in typing.get_args(tp), value
    if tp is type(None):
        return value is None, value
    if tp is bool:
        return isinstance(value, bool), value
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool), value
    if tp is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        return ok, float(value) if ok else value
    if tp is str:
        return isinstance(value, str), value
    if origin in (tuple, list) or tp in (tuple, list):
        if not isinstance(value, (tuple, list)):
            return False, value
        args = typing.get_args(tp)
        if not args:
            return True, tuple(value)
        if len(args) == 2 and args[1] is Ellipsis:
            args = (args[0],) * len(value)
        if len(args) != len(value):
            return False, value
        out = []
        for a, v in zip(args, value):
            ok, v2 = _type_ok(v, a)
            if not ok:
                return False, value
            out.append(v2)
        return True, tuple(out)
    if origin in (dict, Mapping) or tp in (dict, Mapping) or origin is typing.Mapping:
        return isinstance(value, Mapping), dict(value) if isinstance(value, Mapping) else value
    if isinstance(tp, type):
        return isinstance(value, tp), value
    return True, value


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if tp is type(None):
        return "null"
    return getattr(tp, "__name__", str(tp))


def parse_options(cls: type, given: Mapping[str, Any] | Any | None, what: str = "component") -> Any:
    """``cls(**given)`` after checking each value: unknown names, wrong types (``_type_ok``) and values outside
    a field's ``metadata["range"]`` (closed interval) or ``metadata["choices"]`` raise :class:`OptionError`
    naming the option and what it accepts. ``__post_init__`` checks of ``cls`` run too (their ``ValueError``
    becomes an ``OptionError``)."""
    if given is None:
        given = {}
    elif isinstance(given, cls):
        given = {f.name: getattr(given, f.name) for f in fields(cls)}
    elif not isinstance(given, Mapping):
        raise OptionError(f"options of {what} must be a mapping, got {type(given).__name__}")
    known = {f.name: f for f in fields(cls) if f.init}
    unknown = sorted(set(given) - set(known))
    if unknown:
        raise OptionError(f"unknown option{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} for "
                          f"{what}; valid options: {', '.join(known) or 'none'}")
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    for name, value in given.items():
        f = known[name]
        ok, value = _type_ok(value, hints.get(name, Any))
        if not ok:
            raise OptionError(f"{name} of {what} must be {_type_name(hints[name])}, got {given[name]!r}")
        lo_hi = f.metadata.get("range")
        if lo_hi is not None and isinstance(value, (int, float)) and not isinstance(value, bool):
            lo, hi = lo_hi
            if not lo <= value <= hi:
                raise OptionError(f"{name} of {what} must be in [{lo}, {hi}], got {value!r}")
        choices = f.metadata.get("choices")
        if choices is not None and value not in choices:
            raise OptionError(f"{name} of {what} must be one of {', '.join(map(str, choices))}, got {value!r}")
        values[name] = value
    try:
        return cls(**values)
    except (ValueError, TypeError) as e:
        raise OptionError(f"bad options for {what}: {e}") from None


def _plain(v: Any) -> Any:
    if is_dataclass(v) and not isinstance(v, type):
        return {f.name: _plain(getattr(v, f.name)) for f in fields(v)}
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if hasattr(v, "item") and getattr(v, "ndim", 1) == 0:
        return v.item()
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    return str(v)


def resolved_config(name: str, options: Any, component: Any = None) -> dict[str, Any]:
    """JSON-able record of a component: ``name``, its ``options`` and, when the component has a
    ``resolved()`` method, what it chose (``resolved``)."""
    out: dict[str, Any] = {"name": name, "options": _plain(options)}
    if component is not None and callable(getattr(component, "resolved", None)):
        out["resolved"] = _plain(component.resolved())
    return out


def options_help(cls: type) -> str:
    """One line per option of ``cls``: name, default and the field's ``metadata["help"]``."""
    lines = []
    for f in fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else "required")
        extra = f.metadata.get("help", "")
        lines.append(f"{f.name}={default!r}" + (f"  {extra}" if extra else ""))
    return "\n".join(lines)

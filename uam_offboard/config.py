"""Typed, layered configuration: frozen dataclasses described by :func:`param`, loaded
from YAML with one clear error per mistake.

Every parameter has a unit (in its name and in its metadata), a default, a range and a line
of documentation. Loading is layered: dataclass defaults -> YAML file -> overrides (flags).
Unknown keys, wrong types, NaN/inf and out-of-range values raise :class:`ConfigError`
naming the file, the dotted key, the line where known, and what was expected.

Used by the vehicle file (``model.params``), missions (``mission.schema``) and the sim.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from uam_offboard.errors import ConfigError

__all__ = [
    "param",
    "load_yaml",
    "from_mapping",
    "load_dataclass",
    "describe",
    "LineMap",
]

LineMap = dict[str, int]


def param(default: Any = dataclasses.MISSING, *, unit: str, doc: str,
          lo: float | None = None, hi: float | None = None,
          lo_open: bool = False, hi_open: bool = False,
          choices: tuple | None = None, length: int | None = None,
          default_factory: Any = dataclasses.MISSING) -> Any:
    """A dataclass field with a unit, a range and a description.

    ``lo``/``hi`` bound every element (inclusive unless ``*_open``); ``length`` fixes the
    length of a tuple field; ``choices`` restricts a value to a set.
    """
    md = dict(unit=unit, doc=doc, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open,
              choices=choices, length=length)
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=md)
    return dataclasses.field(default=default, metadata=md)


# --------------------------------------------------------------------------- YAML + lines
class _LineLoader(yaml.SafeLoader):
    """SafeLoader that records the line of every mapping key (dotted path -> 1-based line)."""


def _walk(node: yaml.Node, path: str, lines: LineMap) -> None:
    if isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            key = f"{path}.{k.value}" if path else str(k.value)
            lines[key] = k.start_mark.line + 1
            _walk(v, key, lines)
    elif isinstance(node, yaml.SequenceNode):
        for i, v in enumerate(node.value):
            key = f"{path}[{i}]"
            lines[key] = v.start_mark.line + 1
            _walk(v, key, lines)


def load_yaml(path: str | Path) -> tuple[Any, LineMap]:
    """Read a YAML file; return (data, line map). Errors name the file (and line)."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(str(p), None, "file not found", has_got=False)
    if p.is_dir():
        raise ConfigError(str(p), None, "expected a YAML file, got a directory", has_got=False)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(str(p), None, f"cannot read file ({exc})", has_got=False) from None
    try:
        node = yaml.compose(text, Loader=_LineLoader)
        data = yaml.load(text, Loader=_LineLoader)  # noqa: S506 - SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(str(p), None, f"invalid YAML ({problem})", line=line,
                          has_got=False) from None
    lines: LineMap = {}
    if node is not None:
        _walk(node, "", lines)
    return data, lines


# --------------------------------------------------------------------------- conversion
def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _check_range(value: float, md: Mapping[str, Any], err) -> None:
    lo, hi = md.get("lo"), md.get("hi")
    if lo is not None and (value < lo or (md.get("lo_open") and value == lo)):
        err(f"expected a value {'>' if md.get('lo_open') else '>='} {lo}{_unit(md)}", value)
    if hi is not None and (value > hi or (md.get("hi_open") and value == hi)):
        err(f"expected a value {'<' if md.get('hi_open') else '<='} {hi}{_unit(md)}", value)


def _unit(md: Mapping[str, Any]) -> str:
    u = md.get("unit")
    return f" [{u}]" if u and u != "-" else ""


def _convert(tp: Any, value: Any, md: Mapping[str, Any], err, *, file, key, lines) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(args[0], value, md, err, file=file, key=key, lines=lines)
    if dataclasses.is_dataclass(tp):
        return from_mapping(tp, value, file=file, prefix=key, lines=lines)
    if tp is bool:
        if not isinstance(value, bool):
            err("expected true or false", value)
        return value
    if tp in (float, int):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            err(f"expected a number{_unit(md)}", value)
        if tp is int and not (isinstance(value, int) or float(value).is_integer()):
            err("expected an integer", value)
        if not math.isfinite(float(value)):
            err(f"expected a finite number{_unit(md)}", value)
        out = tp(value)
        _check_range(out, md, err)
        if md.get("choices") is not None and out not in md["choices"]:
            err(f"expected one of {list(md['choices'])}", value)
        return out
    if tp is str:
        if not isinstance(value, str):
            err("expected a string", value)
        if md.get("choices") is not None and value not in md["choices"]:
            err(f"expected one of {list(md['choices'])}", value)
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            err(f"expected a list of {md.get('length') or ''} numbers{_unit(md)}".replace("  ", " "),
                value)
        n = md.get("length")
        if n is not None and len(value) != n:
            err(f"expected a list of {n} values{_unit(md)}", value)
        elt = args[0] if args else float
        out = []
        for i, v in enumerate(value):
            sub = f"{key}[{i}]"

            def err_i(expected, got, _sub=sub):
                raise ConfigError(file, _sub, expected, got, lines.get(_sub, lines.get(key)))

            out.append(_convert(elt, v, md, err_i, file=file, key=sub, lines=lines))
        return tuple(out)
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            err("expected a mapping", value)
        return dict(value)
    return value


def from_mapping(cls: type, data: Any, *, file: str | None = None, prefix: str = "",
                 lines: LineMap | None = None, base: Any = None) -> Any:
    """Build the frozen dataclass ``cls`` from a mapping, checking every key.

    ``base`` (an instance of ``cls``) supplies values not in ``data`` (layering);
    otherwise the dataclass defaults do. Missing required keys are errors.
    """
    lines = lines or {}
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(file, prefix or None, f"expected a mapping of {cls.__name__} keys",
                          data, lines.get(prefix))
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for k in data:
        if k not in fields:
            key = f"{prefix}.{k}" if prefix else str(k)
            close = [n for n in fields if n.split("_")[0] == str(k).split("_")[0]]
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(file, key, f"unknown key{hint}; expected one of "
                              f"{sorted(fields)}", has_got=False, line=lines.get(key))
    kwargs = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name in data:
            def err(expected, got, _key=key):
                raise ConfigError(file, _key, expected, got, lines.get(_key))

            kwargs[name] = _convert(hints[name], data[name], f.metadata, err,
                                    file=file, key=key, lines=lines)
        elif base is not None:
            kwargs[name] = getattr(base, name)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(file, key, f"missing required key ({f.metadata.get('doc', '')})",
                              has_got=False, line=lines.get(prefix) if prefix else None)
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(file, prefix or None, str(exc), has_got=False) from None


def load_dataclass(cls: type, path: str | Path, *, section: str | None = None,
                   overrides: Mapping[str, Any] | None = None) -> Any:
    """defaults -> file -> overrides, as one frozen ``cls``."""
    data, lines = load_yaml(path)
    if section is not None:
        if not isinstance(data, Mapping) or section not in data:
            raise ConfigError(str(path), section, "missing section", has_got=False)
        data = data[section]
    obj = from_mapping(cls, data, file=str(path), lines=lines, prefix=section or "")
    if overrides:
        obj = from_mapping(cls, dict(overrides), file="<command line>", base=obj)
    return obj


def describe(cls: type) -> list[tuple[str, str, Any, str]]:
    """(name, unit, default, doc) for every field: for docs and ``--help`` texts."""
    out = []
    for f in dataclasses.fields(cls):
        d = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        out.append((f.name, f.metadata.get("unit", ""), d, f.metadata.get("doc", "")))
    return out

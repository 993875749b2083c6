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
import functools
import math
import sys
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
    "parse_yaml",
    "read_text_limited",
    "MAX_FILE_BYTES",
    "MAX_DEPTH",
    "MAX_NODES",
    "MAX_NUMBER_CHARS",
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
          min_len: int | None = None, max_len: int | None = None,
          default_factory: Any = dataclasses.MISSING) -> Any:
    """A dataclass field with a unit, a range and a description.

    ``lo``/``hi`` bound every element (inclusive unless ``*_open``); ``length`` fixes the
    length of a tuple field, ``min_len``/``max_len`` bound it (the outer list only: e.g. the
    number of vertices, not the 3 coordinates of each) or the length of a string;
    ``choices`` restricts a value to a set.
    """
    md = dict(unit=unit, doc=doc, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open,
              choices=choices, length=length, min_len=min_len, max_len=max_len)
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=md)
    return dataclasses.field(default=default, metadata=md)


# --------------------------------------------------------------------------- YAML + lines
# Limits of the safe loader (docs/missions.md, "Hostile files"). A mission file is about
# 2 KiB, ~150 nodes, 6 levels deep; these bound the work and memory of reading ANY file to well
# under a second whatever it holds (alias bombs, alias loops, deep nesting, huge numbers).
MAX_FILE_BYTES = 64 * 1024    # [B] larger files are refused before parsing (30x a mission)
MAX_DEPTH = 32                # nesting levels of mappings/lists, aliases expanded
MAX_NODES = 10_000            # YAML nodes (mappings, lists, scalars), aliases expanded
MAX_NUMBER_CHARS = 64         # a number written with more characters is refused

_INT_TAG = "tag:yaml.org,2002:int"
_FLOAT_TAG = "tag:yaml.org,2002:float"


class _SafeLimitedLoader(yaml.SafeLoader):
    """PyYAML's SafeLoader with bounds: nesting depth and node count while composing, the
    length of numbers, and scalar conversions that fail with a ConfigError naming the line
    (PyYAML's own constructors raise ValueError/KeyError/... on ``!!int abc``,
    ``!!bool maybe``, ``!!timestamp 2001-13-45``)."""

    def __init__(self, stream, file: str):
        super().__init__(stream)
        self.file = file
        self.depth = 0
        self.nodes = 0
        self.key_of: dict[int, str] = {}   # id(node) -> dotted key (filled by _walk)
        self.alias_marks: dict[tuple[int, int], yaml.Mark] = {}  # (id(seq), index) -> mark

    def fail(self, node_or_mark, expected: str) -> None:
        mark = getattr(node_or_mark, "start_mark", node_or_mark)
        key = self.key_of.get(id(node_or_mark)) or None
        raise ConfigError(self.file, key, expected, line=mark.line + 1 if mark else None,
                          has_got=False)

    def fetch_flow_collection_start(self, TokenClass):
        # the scanner looks up to 1024 characters ahead at every open bracket (a flow key may
        # follow); a run of thousands of '[' makes that quadratic before the composer sees
        # any depth, so flow nesting is bounded here, where it is counted
        if self.flow_level >= MAX_DEPTH:
            self.fail(self.get_mark(), f"nested too deeply; expected at most {MAX_DEPTH} "
                      "levels of mappings and lists")
        super().fetch_flow_collection_start(TokenClass)

    def compose_node(self, parent, index):
        if isinstance(parent, yaml.SequenceNode) and self.check_event(yaml.AliasEvent):
            # an alias item carries the anchor's marks: remember where the alias itself is
            self.alias_marks[(id(parent), index)] = self.peek_event().start_mark
        self.nodes += 1
        if self.nodes > MAX_NODES:
            self.fail(self.peek_event().start_mark, f"too many YAML nodes; expected at most "
                      f"{MAX_NODES} (mappings, lists and values)")
        self.depth += 1
        if self.depth > MAX_DEPTH:
            self.fail(self.peek_event().start_mark, f"nested too deeply; expected at most "
                      f"{MAX_DEPTH} levels of mappings and lists")
        try:
            return super().compose_node(parent, index)
        finally:
            self.depth -= 1


def _guarded(construct, what: str):
    """Wrap one of PyYAML's scalar constructors: over-long numbers and values it cannot
    convert become a ConfigError at the node's line, not a ValueError from deep inside."""

    def constructor(loader: _SafeLimitedLoader, node):
        text = node.value if isinstance(node.value, str) else ""
        if what == "number" and len(text) > MAX_NUMBER_CHARS:
            loader.fail(node, f"a number written with {len(text)} characters; expected at "
                        f"most {MAX_NUMBER_CHARS} (too large to be meaningful)")
        try:
            return construct(loader, node)
        except (ValueError, KeyError, IndexError, AttributeError, OverflowError) as exc:
            shown = text if len(text) <= 40 else text[:40] + "..."
            loader.fail(node, f"cannot read {shown!r} as {node.tag.rsplit(':', 1)[-1]} "
                        f"({type(exc).__name__}); expected a valid {what}")

    return constructor


for _tag, _fn, _what in (
        (_INT_TAG, yaml.constructor.SafeConstructor.construct_yaml_int, "number"),
        (_FLOAT_TAG, yaml.constructor.SafeConstructor.construct_yaml_float, "number"),
        ("tag:yaml.org,2002:bool", yaml.constructor.SafeConstructor.construct_yaml_bool,
         "true or false"),
        ("tag:yaml.org,2002:timestamp",
         yaml.constructor.SafeConstructor.construct_yaml_timestamp, "date")):
    _SafeLimitedLoader.add_constructor(_tag, _guarded(_fn, _what))


def _key_label(node: yaml.Node) -> str:
    if isinstance(node, yaml.ScalarNode):
        return str(node.value)
    return "<complex key>"


def _walk(root: yaml.Node, file: str, key_of: dict[int, str],
          alias_marks: dict[tuple[int, int], yaml.Mark]) -> LineMap:
    """Visit the node graph as the constructed data will be (aliases expanded), without
    recursion: record the line of every key (dotted path -> 1-based line) and refuse alias
    loops, alias bombs (more than MAX_NODES nodes once expanded), nesting deeper than
    MAX_DEPTH and duplicate keys (YAML lets a repeated key silently replace the first; in a
    config file that hides a mistake, e.g. two ``type:`` in one segment)."""
    lines: LineMap = {}
    count = 0
    # (node, dotted key, depth, parent entry) - the parent chain finds alias loops
    stack: list[tuple] = [(root, "", 1, None)]
    while stack:
        entry = stack.pop()
        node, path, depth, _parent = entry
        count += 1
        key_of.setdefault(id(node), path)
        if count > MAX_NODES or depth > MAX_DEPTH:
            _refuse_expansion(file, entry, key_of, lines, count > MAX_NODES)
        children = []
        if isinstance(node, yaml.MappingNode):
            seen: dict[str, int] = {}
            for k, v in node.value:
                name = _key_label(k)
                key = f"{path}.{name}" if path else name
                line = k.start_mark.line + 1
                if name in seen and isinstance(k, yaml.ScalarNode):
                    raise ConfigError(file, key, f"duplicate key (first given on line "
                                      f"{seen[name]}); expected each key once", line=line,
                                      has_got=False)
                seen[name] = line
                lines.setdefault(key, line)
                children.append((v, key, depth + 1, entry))
        elif isinstance(node, yaml.SequenceNode):
            for i, v in enumerate(node.value):
                key = f"{path}[{i}]"
                mark = alias_marks.get((id(node), i), v.start_mark)
                lines.setdefault(key, mark.line + 1)
                children.append((v, key, depth + 1, entry))
        stack.extend(reversed(children))   # visit in document order: an anchor before its aliases
    return lines


def _refuse_expansion(file: str, entry: tuple, key_of: dict[int, str], lines: LineMap,
                      too_many: bool) -> None:
    """The error for a walk that went too far: name the alias that caused it (an alias is a
    node met at a second path) and say whether it is a loop, a bomb or plain deep nesting."""
    chain = []
    while entry is not None:
        chain.append(entry)
        entry = entry[3]
    chain.reverse()   # root first
    for k, (node, path, _, _) in enumerate(chain):
        for j in range(k):
            if chain[j][0] is node:   # this node is its own ancestor: an alias loop
                raise ConfigError(file, path or None, f"an alias loop (the anchor at "
                                  f"{chain[j][1] or 'the top'} is used inside itself); "
                                  "expected a tree", line=lines.get(path), has_got=False)
    aliases = [e for e in chain if key_of.get(id(e[0])) != e[1]]
    node, path, _, _ = aliases[0] if aliases else chain[-1]
    line = lines.get(path) or node.start_mark.line + 1
    if too_many:
        what = (f"more than {MAX_NODES} YAML nodes once aliases are expanded"
                + (" (an alias bomb)" if aliases else ""))
        raise ConfigError(file, path or None, f"{what}; expected a smaller file", line=line,
                          has_got=False)
    raise ConfigError(file, path or None, f"nested deeper than {MAX_DEPTH} levels once aliases "
                      "are expanded; expected a flatter file", line=line, has_got=False)


def read_text_limited(path: str | Path, what: str = "a YAML file") -> str:
    """The text of ``path`` (UTF-8), at most MAX_FILE_BYTES; errors name the file."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(str(p), None, "file not found", has_got=False)
    if p.is_dir():
        raise ConfigError(str(p), None, f"expected {what}, got a directory", has_got=False)
    try:
        with p.open("rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(str(p), None, f"cannot read file ({exc.strerror or exc})",
                          has_got=False) from None
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigError(str(p), None, f"file larger than {MAX_FILE_BYTES // 1024} KiB; "
                          f"expected {what} of at most {MAX_FILE_BYTES // 1024} KiB",
                          has_got=False)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(str(p), None, f"cannot read file (not UTF-8 text: byte {exc.start})",
                          has_got=False) from None


def parse_yaml(text: str, file: str) -> tuple[Any, LineMap]:
    """Parse one YAML document with the safe, bounded loader; return (data, line map).
    Every failure is a ConfigError naming ``file`` (and the line and key where known)."""
    loader = None
    try:
        loader = _SafeLimitedLoader(text, file)   # the reader refuses control characters
        node = loader.get_single_node()
        lines: LineMap = {}
        if node is not None:
            lines = _walk(node, file, loader.key_of, loader.alias_marks)
            data = loader.construct_document(node)
        else:
            data = None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        context = getattr(exc, "context", None)
        if context and not context.startswith("while "):   # e.g. a duplicate anchor
            cmark = getattr(exc, "context_mark", None)
            at = f" (line {cmark.line + 1})" if cmark is not None else ""
            problem = f"{context}{at}, {problem}"
        if isinstance(exc, yaml.reader.ReaderError) and isinstance(exc.position, int):
            line = text.count("\n", 0, exc.position) + 1   # a control character
        raise ConfigError(file, None, f"invalid YAML ({problem})", line=line,
                          has_got=False) from None
    finally:
        if loader is not None:
            loader.dispose()
    return data, lines


def load_yaml(path: str | Path) -> tuple[Any, LineMap]:
    """Read a YAML file; return (data, line map). Errors name the file (and line).

    The loader is PyYAML's SafeLoader bounded by MAX_FILE_BYTES, MAX_DEPTH, MAX_NODES (aliases
    expanded) and MAX_NUMBER_CHARS; duplicate keys are errors."""
    return parse_yaml(read_text_limited(path), str(path))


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


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'s' * (n != 1)}"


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
        try:
            as_float = float(value)
        except OverflowError:   # an int beyond the float range (YAML ints are unbounded)
            as_float = math.inf
        if tp is int and not (isinstance(value, int) or as_float.is_integer()):
            err("expected an integer", value)
        if not math.isfinite(as_float):
            err(f"expected a finite number{_unit(md)}", value)
        if as_float != 0.0 and abs(as_float) < sys.float_info.min:
            err(f"expected 0 or a number of magnitude >= {sys.float_info.min:.3g}{_unit(md)} "
                "(a denormal is too small to be meaningful)", value)
        out = tp(value)
        _check_range(out, md, err)
        if md.get("choices") is not None and out not in md["choices"]:
            err(f"expected one of {list(md['choices'])}", value)
        return out
    if tp is str:
        if not isinstance(value, str):
            err("expected a string", value)
        if md.get("max_len") is not None and len(value) > md["max_len"]:
            err(f"expected a string of at most {md['max_len']} characters", value)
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
        lo_n, hi_n = md.get("min_len"), md.get("max_len")
        if lo_n is not None and len(value) < lo_n:
            err(f"expected a list of at least {_plural(lo_n, 'item')}", list(value))
        if hi_n is not None and len(value) > hi_n:
            err(f"expected a list of at most {_plural(hi_n, 'item')}", list(value))
        elt = args[0] if args else float
        inner = {k: v for k, v in md.items() if k not in ("min_len", "max_len")}
        out = []
        for i, v in enumerate(value):
            sub = f"{key}[{i}]"

            def err_i(expected, got, _sub=sub):
                raise ConfigError(file, _sub, expected, got, lines.get(_sub, lines.get(key)))

            out.append(_convert(elt, v, inner, err_i, file=file, key=sub, lines=lines))
        return tuple(out)
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            err("expected a mapping", value)
        return dict(value)
    return value


@functools.lru_cache(maxsize=256)
def _type_hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def from_mapping(cls: type, data: Any, *, file: str | None = None, prefix: str = "",
                 lines: LineMap | None = None, base: Any = None) -> Any:
    """Build the frozen dataclass ``cls`` from a mapping, checking every key.

    ``base`` (an instance of ``cls``) supplies values not in ``data`` (layering);
    otherwise the dataclass defaults do. Missing required keys are errors.
    """
    lines = lines or {}
    if data is None and not prefix:
        data = {}   # an empty file / no section at all: every key at its default
    if not isinstance(data, Mapping):
        # ``safety: null`` (or ``safety:`` followed by comments only) is a mistake, not
        # "defaults": write ``safety: {}`` for that
        hint = " (for all defaults write {})" if data is None else ""
        raise ConfigError(file, prefix or None, f"expected a mapping of {cls.__name__} "
                          f"keys{hint}", data, lines.get(prefix))
    hints = _type_hints(cls)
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

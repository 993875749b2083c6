"""A seeded mutation fuzzer for mission files (issue 11, item 7).

Starting from the shipped missions, each case applies one to three mutations, of one of two
kinds:

* **data** cases mutate the parsed mission (delete, retype or swap keys, extreme numbers, NaN,
  denormals, huge ints, bools for numbers, empty, truncated or repeated lists, unknown keys,
  ``null`` sections, deep nesting) and hand it to the typed layer (``from_mapping`` and the
  mission builder) directly - the layer where a wrong type used to escape as TypeError;
  ``full=True`` writes them out as YAML and loads the file instead (slower: PyYAML's pure
  Python parser costs ~40 us per node);
* **text** cases mutate the file as shipped (truncation, YAML syntax characters, duplicated,
  swapped or re-indented lines, number literals PyYAML finds hard, anchors and aliases, alias
  bombs and loops, deep nesting) and load the file through the bounded safe loader.

The oracle: a valid Mission, or a MissionError whose message is ONE line starting with the
file's name, at most MAX_MESSAGE_CHARS long. Anything else is a failure, reported with the
case number that reproduces it: ``mutate(Random(case_seed(seed, i)), seeds)``.

Used by tests/unit/test_mission_fuzz.py (10,000+ cases in-process) and tools/fuzz_missions.py
(larger runs, timing). Time is an input (``clock``), as everywhere in the pure core.
"""

from __future__ import annotations

import datetime
import math
import random
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from uam_offboard.errors import MissionError
from uam_offboard.mission.loader import _build, load_mission
from uam_offboard.mission.vehicle import VehicleLimits

__all__ = ["Seed", "Case", "load_seeds", "mutate", "case_seed", "check_case", "FuzzReport",
           "run_fuzz"]

MAX_MESSAGE_CHARS = 1000   # a refusal longer than this is a failure (unbounded "got")
_PAPER = VehicleLimits.paper()


@dataclass(frozen=True)
class Seed:
    name: str
    text: str        # the file as shipped (comments, flow style)
    data: Any        # parsed


def load_seeds(missions_dir: str | Path) -> list[Seed]:
    """The shipped missions (``missions/*.yaml``) as fuzzing seeds."""
    out = []
    for p in sorted(Path(missions_dir).glob("*.yaml")):
        text = p.read_text(encoding="utf-8")
        out.append(Seed(p.stem, text, yaml.safe_load(text)))
    if not out:
        raise FileNotFoundError(f"no *.yaml seeds in {missions_dir}")
    return out


def case_seed(seed: int, i: int) -> int:
    """The random seed of case ``i`` of a run seeded ``seed`` (each case reproducible alone)."""
    return (seed * 1_000_003 + i) & 0xFFFFFFFF


# --------------------------------------------------------------------------- values
def _deep(n: int) -> Any:
    v: Any = 1
    for _ in range(n):
        v = [v]
    return v


_HOSTILE_VALUES: tuple[Any, ...] = (
    None, True, False, 0, -1, 1, 2**31, 10**30, -(10**30), 1e308, -1e308, 1e-308, 5e-324,
    1e-310, -0.0, math.nan, math.inf, -math.inf, 0.5, 1e-7, 3600.0, 3601.0, 86400.0 * 365 * 30,
    "", "x", "hold", "polygon", "cngftsm", "box", "keyframes", "a" * 3000, "\n\t\x00",
    [], [1], [1, 2, 3], [[1, 2, 3]], [[]], [None], [math.nan] * 3, [[0, 0, 0]] * 3, {},
    {"a": 1}, {"type": "hold"}, {"duration_s": 1}, datetime.date(2001, 12, 14),
)

# number literals as text (YAML 1.1 forms PyYAML resolves, and near misses)
_NUMBER_TEXTS = ("1e309", "-1e309", "0x" + "f" * 60, "0x" + "f" * 70, "1" * 70, "9" * 5000,
                 ".nan", "-.inf", ".inf", "1:2:3", "1:" * 40 + "1", "0b101", "0o7", "0777",
                 "1_000", "+.5", "5e-324", "1.0e+9", "1.0e9", "1e-400", "-0", "0.", "~",
                 "null", "yes", "off", "2001-12-14", "2001-13-45", "2001-12-14t21:59:43.10-05:00",
                 "!!int abc", "!!float x", "!!bool maybe", "!!timestamp soon", "!!binary zz",
                 "!!str 3", "!!set {a, b}", "!!omap [a]", "!!python/object:os.system x",
                 "&n 1", "*undefined")

_SYNTAX = (":", ": ", "- ", "[", "]", "{", "}", ",", "&a ", "*a", "&a", "!!int ", "!!map ",
           "!!python/name:os.system ", "---\n", "...\n", "%YAML 1.1\n", "%TAG ! !x\n", "\t",
           "\x00", "\ufeff", "\x85", "? ", "|", ">", "'", '"', "#", "<<: *a\n", "\n  ", "  ",
           "\n", "@", "`", "%", "\\", "\u2028")

_UNKNOWN_KEYS = ("segmnets", "duration", "speed", "x", "", "type", "<<", "1", "null", "true",
                 "sim", "safety")


# --------------------------------------------------------------------------- tree helpers
def _paths(data: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (tuple of keys/indices) into ``data``, the root included."""
    out = [prefix]
    if isinstance(data, dict):
        for k, v in data.items():
            out.extend(_paths(v, (*prefix, k)))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            out.extend(_paths(v, (*prefix, i)))
    return out


def _copy_tree(data: Any) -> Any:
    """A copy of a parsed YAML tree (dicts, lists, immutable scalars): deepcopy's work
    without its memo, several times faster (the fuzzer copies a seed for every case)."""
    if isinstance(data, dict):
        return {k: _copy_tree(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_copy_tree(v) for v in data]
    return data


def _get(data: Any, path: tuple) -> Any:
    for p in path:
        data = data[p]
    return data


def _set(data: Any, path: tuple, value: Any) -> Any:
    if not path:
        return value
    _get(data, path[:-1])[path[-1]] = value
    return data


def _extreme_number(rng: random.Random, x: float) -> Any:
    return rng.choice((x * 1e300, x * 1e-300, -x, x + 1, x - 1, 0, x * 1000, x / 1000,
                       float(x) if not isinstance(x, bool) else 1.5, int(x) if
                       math.isfinite(x) else 0, 5e-324, 1e308, math.nan, -math.inf,
                       10**40, str(x), [x], {"v": x}, x is None, None))


def _mutate_data(rng: random.Random, data: Any) -> tuple[Any, str]:
    paths = _paths(data)
    path = rng.choice(paths)
    node = _get(data, path)
    ops = ["retype", "swap", "extreme", "unknown", "delete", "list", "null_parent", "nest"]
    op = rng.choice(ops)
    where = ".".join(map(str, path)) or "<root>"
    if op == "delete" and path:
        parent = _get(data, path[:-1])
        del parent[path[-1]]
        return data, f"delete {where}"
    if op == "swap":
        other = rng.choice(paths)
        a, b = _copy_tree(_get(data, other)), _copy_tree(node)
        if other and path and not _is_prefix(path, other) and not _is_prefix(other, path):
            _set(data, path, a)
            _set(data, other, b)
            return data, f"swap {where} <-> {'.'.join(map(str, other))}"
        op = "retype"
    if op == "extreme" and isinstance(node, (int, float)):
        return _set(data, path, _extreme_number(rng, node)), f"extreme number at {where}"
    if op == "unknown" and isinstance(node, dict):
        node[rng.choice(_UNKNOWN_KEYS)] = rng.choice(_HOSTILE_VALUES)
        return data, f"unknown key in {where}"
    if op == "list" and isinstance(node, list):
        kind = rng.choice(("empty", "repeat", "truncate", "extend", "shuffle"))
        if kind == "empty":
            node.clear()
        elif kind == "repeat" and node:
            node.extend(_copy_tree(node) * rng.choice((1, 10, 300)))
        elif kind == "truncate" and node:
            del node[rng.randrange(len(node)):]
        elif kind == "extend":
            node.append(rng.choice(_HOSTILE_VALUES))
        else:
            rng.shuffle(node)
        return data, f"list {kind} at {where}"
    if op == "null_parent" and path:
        return _set(data, path[:-1], None) if len(path) > 1 else {path[0]: None}, \
            f"null at {'.'.join(map(str, path[:-1])) or '<root>'}"
    if op == "nest" and len(path) < 60:
        # nested lists deeper than the loader's limit; bounded so that the generator's own
        # (recursive) YAML dumper of --full runs can write them
        return _set(data, path, _deep(rng.choice((5, 31, 40, 100)))), f"deep nest at {where}"
    value = _copy_tree(rng.choice(_HOSTILE_VALUES))
    return _set(data, path, value), f"retype {where} -> {type(value).__name__}"


def _is_prefix(a: tuple, b: tuple) -> bool:
    return len(a) <= len(b) and b[:len(a)] == a


_NUMBER_RE = re.compile(r"(?<![\w.])-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?(?![\w.])")


def _mutate_text(rng: random.Random, text: str) -> tuple[str, str]:
    op = rng.choice(("truncate", "delete", "insert", "dupline", "swaplines", "indent",
                     "number", "anchor", "bomb", "loop", "deep", "replace_line"))
    lines = text.splitlines(keepends=True) or [""]
    if op == "truncate" and text:
        n = rng.randrange(len(text))
        return text[:n], f"truncate at {n}"
    if op == "delete" and text:
        a = rng.randrange(len(text))
        b = min(len(text), a + rng.choice((1, 1, 2, 5, 20)))
        return text[:a] + text[b:], f"delete {a}:{b}"
    if op == "insert":
        a = rng.randrange(len(text) + 1)
        s = rng.choice(_SYNTAX)
        return text[:a] + s + text[a:], f"insert {s!r} at {a}"
    if op == "dupline":
        i = rng.randrange(len(lines))
        return "".join(lines[:i + 1] + lines[i:]), f"duplicate line {i + 1}"
    if op == "swaplines" and len(lines) > 1:
        i, j = rng.sample(range(len(lines)), 2)
        lines[i], lines[j] = lines[j], lines[i]
        return "".join(lines), f"swap lines {i + 1}, {j + 1}"
    if op == "indent":
        i = rng.randrange(len(lines))
        lines[i] = rng.choice(("", " ", "  ", "    ", "\t")) + lines[i].lstrip(" ")
        return "".join(lines), f"re-indent line {i + 1}"
    if op == "number":
        found = list(_NUMBER_RE.finditer(text))
        if found:
            m = rng.choice(found)
            s = rng.choice(_NUMBER_TEXTS)
            return text[:m.start()] + s + text[m.end():], f"number {m.group()!r} -> {s[:20]!r}"
    if op == "anchor":
        found = list(re.finditer(r": (?=\S)", text))
        if len(found) >= 2:
            a, b = sorted(rng.sample(found, 2), key=lambda m: m.start())
            text = text[:b.end()] + "*z " + text[b.end():]   # may break: that is the point
            text = text[:a.end()] + "&z " + text[a.end():]
            return text, "anchor + alias"
    if op == "bomb":
        w = rng.choice((3, 10, 50))
        levels = rng.choice((3, 6, 12))
        rows = [f"b0: &b0 [{', '.join(['x'] * w)}]"]
        rows += [f"b{i}: &b{i} [{', '.join([f'*b{i - 1}'] * w)}]" for i in range(1, levels)]
        return "\n".join(rows) + "\n" + text, f"alias bomb {w}^{levels}"
    if op == "loop":
        return "loop: &l [1, *l]\n" + text, "alias loop"
    if op == "deep":
        n = rng.choice((31, 33, 100, 5000))
        style = rng.choice(("flow", "block"))
        if style == "flow":
            deep = "deep: " + "[" * n + "]" * n + "\n"
        else:
            deep = "".join("  " * k + f"d{k}:\n" for k in range(min(n, 300))) + \
                "  " * min(n, 300) + "x: 1\n"
        return deep + text, f"deep {style} {n}"
    i = rng.randrange(len(lines))
    junk = rng.choice(("- ", "? x\n", ": :\n", "key: [\n", "!!\n", "&&\n", "*\n", "''\n",
                       "\"\\q\"\n", "x: y: z\n"))
    lines[i] = junk
    return "".join(lines), f"replace line {i + 1} with {junk!r}"


@dataclass(frozen=True)
class Case:
    kind: str        # "data" or "text"
    what: str        # the seed and the mutations applied
    data: Any = None
    text: str = ""


def mutate(rng: random.Random, seeds: Sequence[Seed], text_share: float = 0.25) -> Case:
    """One fuzz case; deterministic for a given ``rng`` state. ``text_share`` of the cases
    are text cases."""
    seed = rng.choice(seeds)
    what = [seed.name]
    if rng.random() >= text_share:
        data = _copy_tree(seed.data)
        for _ in range(rng.choice((1, 1, 1, 2, 3))):
            data, desc = _mutate_data(rng, data)
            what.append(desc)
        return Case("data", "; ".join(what), data=data)
    text = seed.text
    for _ in range(rng.choice((1, 1, 2))):
        text, desc = _mutate_text(rng, text)
        what.append(desc)
    return Case("text", "; ".join(what), text=text)


def _dump(data: Any) -> str:
    dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)   # generating only: C is fine
    return yaml.dump(data, Dumper=dumper, sort_keys=False, allow_unicode=True)


# --------------------------------------------------------------------------- the oracle
@dataclass
class FuzzReport:
    cases: int = 0
    valid: int = 0
    refused: int = 0
    failures: list[tuple[int, str, str]] = field(default_factory=list)  # (case, what, error)
    slowest_s: float = 0.0
    slowest_case: int = -1
    elapsed_s: float = 0.0
    refusals_by_kind: dict[str, int] = field(default_factory=dict)
    by_kind: dict[str, int] = field(default_factory=dict)   # data / text cases run

    @property
    def cases_per_s(self) -> float:
        return self.cases / self.elapsed_s if self.elapsed_s > 0 else math.nan


def check_case(case: Case, path: Path, *, full: bool = False,
               vehicle: VehicleLimits | None = None) -> tuple[str, str]:
    """Load one case: ("valid", name) or ("refused", message). Text cases (and, with
    ``full``, data cases dumped as YAML) are written to ``path`` and loaded from it; data
    cases go to the typed layer directly, named ``path`` as if read from it.
    Raises AssertionError if the outcome breaks the contract; other exceptions propagate."""
    try:
        if case.kind == "text" or full:
            text = case.text if case.kind == "text" else _dump(case.data)
            path.write_text(text, encoding="utf-8", errors="surrogatepass")
            m = load_mission(path, vehicle=vehicle)
        else:
            m = _build(case.data, {}, str(path), str(path), vehicle or _PAPER)
    except MissionError as exc:
        msg = str(exc)
        assert "\n" not in msg and "\r" not in msg, f"multi-line message {msg!r}"
        assert msg.startswith(f"{path}"), f"message does not name the file: {msg!r}"
        assert len(msg) <= MAX_MESSAGE_CHARS, f"message of {len(msg)} characters"
        return "refused", msg
    assert math.isfinite(m.duration_s) and m.duration_s > 0
    return "valid", m.name


def _kind(msg: str, path: Path) -> str:
    rest = msg[len(str(path)):].lstrip(":0123456789 ")
    key, _, expected = rest.partition(": ")
    if not expected:
        expected, key = key, ""
    return re.sub(r"-?\d[\d.e+-]*|'[^']*'|\[[^\]]*\]", "#", expected)[:48]


def run_fuzz(n: int, seeds: Sequence[Seed], workdir: str | Path, *, seed: int = 0,
             start: int = 0, clock: Callable[[], float] | None = None, full: bool = False,
             text_share: float = 0.25, stop_after_failures: int = 20) -> FuzzReport:
    """Run cases ``start .. start + n - 1``; every failure is recorded with its case number."""
    report = FuzzReport()
    path = Path(workdir) / "fuzz_case.yaml"
    t_run = clock() if clock else 0.0
    for i in range(start, start + n):
        case = mutate(random.Random(case_seed(seed, i)), seeds, text_share)
        t0 = clock() if clock else 0.0
        try:
            outcome, detail = check_case(case, path, full=full)
        except Exception as exc:   # noqa: BLE001 - the fuzzer's job is to catch anything
            report.failures.append((i, case.what, f"{type(exc).__name__}: {exc}"[:500]))
            outcome, detail = "failed", ""
        if clock:
            dt = clock() - t0
            if dt > report.slowest_s:
                report.slowest_s, report.slowest_case = dt, i
        report.cases += 1
        report.by_kind[case.kind] = report.by_kind.get(case.kind, 0) + 1
        if outcome == "valid":
            report.valid += 1
        elif outcome == "refused":
            report.refused += 1
            k = _kind(detail, path)
            report.refusals_by_kind[k] = report.refusals_by_kind.get(k, 0) + 1
        if len(report.failures) >= stop_after_failures:
            break
    if clock:
        report.elapsed_s = clock() - t_run
    return report

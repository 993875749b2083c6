"""The package's boundaries, checked on the source (numba itself imports socket and logging,
so sys.modules cannot tell):

- the pure cores (model, control, mission, flight, the study's maths, frames) import no
  asyncio, sockets, threads, logging, MAVLink or MAVSDK, and no clock (STYLE.md rule 1);
- the package's own layers: every import (also the lazy ones inside functions) follows the
  arrows ``link -> flight -> app``; ``records`` and ``sim`` do not import ``app``; ``flight``
  imports no ``app``, ``records``, ``sim`` or ``link.vehicle``; the package graph has no
  cycle; ``mission`` does not import rich; ``sim`` does not import ``study``; ``replay`` and
  ``report`` do not import each other's private names.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[2] / "uam_offboard"
PURE = sorted([*(PKG / "model").glob("*.py"), *(PKG / "control").glob("*.py"),
               *(PKG / "mission").glob("*.py"), *(PKG / "flight").glob("*.py"), PKG / "study" / "runner.py",
               PKG / "study" / "metrics.py", PKG / "study" / "disturbances.py",
               PKG / "frames.py", PKG / "rotations.py"])
PURE = [p for p in PURE if p.name != "cli.py"]  # command-line glue may print and time
FORBIDDEN = {"asyncio", "socket", "threading", "logging", "mavsdk", "pymavlink", "time",
             "subprocess", "selectors"}


@pytest.mark.parametrize("path", PURE, ids=lambda p: str(p.relative_to(PKG)))
def test_pure_core_imports_no_io(path):
    tree = ast.parse(path.read_text())
    bad = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            bad |= {a.name.split(".")[0] for a in node.names} & FORBIDDEN
        elif isinstance(node, ast.ImportFrom) and node.module:
            bad |= {node.module.split(".")[0]} & FORBIDDEN
    assert not bad, f"{path.name} imports {sorted(bad)}"


# ----------------------------------------------------------------------- the import graph
def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[str, tuple[str, ...], int]]:
    """(module, names, line) of every import in ``path``, relative ones resolved; imports
    under ``if TYPE_CHECKING:`` do not count (they never run)."""
    tree = ast.parse(path.read_text())
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip |= {id(n) for b in node.body for n in ast.walk(b)}
    me = _module_name(path).split(".")
    pkg = me if path.name == "__init__.py" else me[:-1]
    out = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out += [(a.name, (), node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level:
                base = pkg[:len(pkg) - node.level + 1]
                mod = ".".join([*base, mod] if mod else base)
            out.append((mod, tuple(a.name for a in node.names), node.lineno))
    return out


SOURCES = sorted(PKG.rglob("*.py"))
GRAPH = {_module_name(p): _imports(p) for p in SOURCES}


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _edges(src_layer: str):
    for mod, imps in GRAPH.items():
        if _layer(mod) != src_layer:
            continue
        for target, names, line in imps:
            if target.startswith("uam_offboard"):
                yield mod, target, names, line


@pytest.mark.parametrize(("src", "banned"), [
    ("link", {"flight", "app", "records", "sim", "study", "campaign"}),
    ("flight", {"app", "records", "sim", "study", "campaign"}),
    ("records", {"app", "campaign"}),
    ("sim", {"app", "flight", "records", "link", "campaign"}),
    ("control", {"app", "flight", "records", "link", "sim", "mission", "study"}),
    ("model", {"app", "flight", "records", "link", "sim", "mission", "control", "study"}),
    ("mission", {"app", "flight", "records", "link", "sim", "study"}),
])
def test_imports_run_down_the_layers(src, banned):
    bad = [f"{mod}:{line} imports {target}" for mod, target, _, line in _edges(src)
           if _layer(target) in banned]
    assert not bad, "\n".join(bad)


def test_flight_does_not_import_the_mavsdk_link():
    bad = [f"{mod}:{line}" for mod, target, _, line in _edges("flight")
           if target.startswith("uam_offboard.link.vehicle")]
    assert not bad


def test_the_package_graph_has_no_cycle():
    layers = {_layer(m) for m in GRAPH} - {""}
    deps = {lay: set() for lay in layers}
    for mod, imps in GRAPH.items():
        a = _layer(mod)
        for target, _, _ in imps:
            b = _layer(target) if target.startswith("uam_offboard.") else ""
            if a and b and a != b and b in deps:
                deps[a].add(b)
    state: dict[str, int] = {}

    def visit(n, path):
        state[n] = 1
        for m in deps[n]:
            if state.get(m) == 1:
                raise AssertionError("import cycle: " + " -> ".join([*path, n, m]))
            if m not in state:
                visit(m, [*path, n])
        state[n] = 2

    for n in sorted(deps):
        if n not in state:
            visit(n, [])


def test_report_and_replay_share_no_private_names():
    pair = {"uam_offboard.records.report", "uam_offboard.records.replay"}
    bad = [f"{mod}:{line} imports {names} from {target}"
           for mod in pair for target, names, line in GRAPH[mod]
           if target in pair - {mod} and any(n.startswith("_") for n in names)]
    assert not bad


def test_the_telemetry_cache_knows_no_simulator_names():
    text = (PKG / "link" / "telemetry.py").read_text()
    for name in ("ARM_Q1", "DIST_F", "ARM_RF", "WIND\"", "ARM_DQ1"):
        assert name not in text, name


def test_mission_does_not_import_rich():
    bad = [f"{mod}:{line}" for mod, imps in GRAPH.items() if _layer(mod) == "mission"
           and not mod.endswith(".cli") for target, _, line in imps if target.startswith("rich")]
    assert not bad, bad


def test_sim_does_not_import_study():
    bad = [f"{mod}:{line}" for mod, target, _, line in _edges("sim")
           if _layer(target) == "study"]
    assert not bad, bad


def test_the_fly_driver_stays_thin():
    # issue 14 item 2: the runner performs the flight core's actions over the link (<= 400
    # lines); logic that grows in it belongs in flight/ (the rules) or app/tick_io.py (the I/O)
    n = len((PKG / "app" / "runner.py").read_text().splitlines())
    assert n <= 400, f"app/runner.py has {n} lines (> 400): move the growth out of the driver"

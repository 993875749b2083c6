"""The pure cores import no asyncio, sockets, threads, logging, MAVLink or MAVSDK, and no
clock (STYLE.md rule 1). Checked on the source: numba itself imports socket and logging, so
sys.modules cannot tell."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[2] / "uam_offboard"
PURE = sorted([*(PKG / "model").glob("*.py"), *(PKG / "control").glob("*.py"),
               *(PKG / "mission").glob("*.py"), PKG / "study" / "runner.py",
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

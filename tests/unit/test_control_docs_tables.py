"""The reference tables of every gain and vehicle parameter in docs/control.md and
docs/model.md are the code's (unit, default, range, underactuated default): a change to one
without the other fails here."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from uam_offboard.control.config import (
    ControllerConfig,
    RbfGains,
    SmGains,
    SmpidGains,
    SurfaceGains,
    default_config,
)
from uam_offboard.model.params import UamParams

DOCS = Path(__file__).resolve().parents[2] / "docs"
BEGIN, END = "<!-- generated: {} -->", "<!-- end generated -->"


def _fmt(v):
    if isinstance(v, tuple):
        return "(" + ", ".join(_fmt(x) for x in v) + ")" if len(set(v)) > 1 else f"{_fmt(v[0])} x{len(v)}"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def _range(md):
    lo, hi = md.get("lo"), md.get("hi")
    if md.get("choices"):
        return " \\| ".join(md["choices"])
    if lo is None and hi is None:
        return "-"
    a = "-inf" if lo is None else ("(" if md.get("lo_open") else "[") + f"{lo:g}"
    b = "inf" if hi is None else f"{hi:g}" + (")" if md.get("hi_open") else "]")
    return f"{a}, {b}"


def _rows(cls, prefix, under=None):
    out = []
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default):
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        md = f.metadata
        cells = [f"`{prefix}{f.name}`", md.get("unit", "-"), _fmt(default), _range(md)]
        if under is not None:
            cells.append(_fmt(getattr(under, f.name)))
        out.append("| " + " | ".join(cells) + " |")
    return out


def gains_table() -> str:
    full, und = default_config("cngftsm", "full"), default_config("cngftsm", "underactuated")
    lines = ["| field | unit | default (full) | range | underactuated default |",
             "|---|---|---|---|---|"]
    lines += _rows(ControllerConfig, "", und)
    for attr, cls in (("position", SurfaceGains), ("attitude", SurfaceGains),
                      ("rbf_position", RbfGains), ("rbf_attitude", RbfGains),
                      ("sm_position", SmGains), ("sm_attitude", SmGains),
                      ("smpid_position", SmpidGains), ("smpid_attitude", SmpidGains)):
        sub_full, sub_und = getattr(full, attr), getattr(und, attr)
        for row, f in zip(_rows(cls, f"{attr}.", sub_und), dataclasses.fields(cls), strict=True):
            # the default of a nested loop is the full variant's, not the class's
            cells = row.split(" | ")
            cells[2] = _fmt(getattr(sub_full, f.name))
            lines.append(" | ".join(cells))
    return "\n".join(lines)


def vehicle_table() -> str:
    return "\n".join(["| field | unit | default (Table 1) | range |", "|---|---|---|---|"]
                     + _rows(UamParams, "model."))


@pytest.mark.parametrize("doc, name, make", [("control.md", "gains", gains_table),
                                              ("model.md", "vehicle", vehicle_table)])
def test_docs_reference_table_is_the_codes(doc, name, make):
    text = (DOCS / doc).read_text()
    start = BEGIN.format(name)
    assert start in text, f"docs/{doc} lacks the {start} block"
    body = text.split(start, 1)[1].split(END, 1)[0].strip()
    want = make()
    assert body == want, f"docs/{doc} {name} table differs from the code; regenerate with\n" \
                         f"python -c 'from tests.unit.test_control_docs_tables import {make.__name__} as f; print(f())'"

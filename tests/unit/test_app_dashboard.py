"""The dashboard says when the pilot took over and when the log is incomplete."""

from __future__ import annotations

import io

from rich.console import Console

from uam_offboard.app.dashboard import Dashboard


def render(view_changes) -> str:
    d = Dashboard(enabled=True, console=Console(file=io.StringIO(), force_terminal=True,
                                                width=120))
    for k, v in view_changes.items():
        setattr(d.view, k, v)
    return d._render().plain


def test_a_takeover_is_shown_first_and_the_app_says_it_sends_nothing():
    text = render({"takeover": "pilot took over: mode POSCTL"})
    first = text.splitlines()[0]
    assert "PILOT" in first and "mode POSCTL" in first and "sends nothing" in first


def test_a_log_fault_is_shown():
    assert "incomplete: disk full" in render({"log_fault": "disk full"})


def test_a_normal_view_has_neither():
    text = render({})
    assert "PILOT" not in text and "incomplete" not in text

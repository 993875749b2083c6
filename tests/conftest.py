"""Suite-wide settings (pytest options are in pyproject.toml).

Per-test timeouts come from pytest-timeout (the ``test`` extra). A venv made before it was a
dependency still runs the suite - without timeouts, said in the header - rather than failing
on the unknown ``timeout`` option: ``pip install -e '.[test]'`` brings it."""

from __future__ import annotations

import pytest


def _have_timeout(pluginmanager) -> bool:
    return pluginmanager.has_plugin("timeout")


def pytest_addoption(parser, pluginmanager):
    if not _have_timeout(pluginmanager):
        parser.addini("timeout", "per-test timeout [s] (needs pytest-timeout)")
        parser.addini("timeout_method", "signal or thread (needs pytest-timeout)")


def pytest_configure(config):
    if not _have_timeout(config.pluginmanager):
        config.addinivalue_line("markers", "timeout(seconds): per-test timeout (needs "
                                "pytest-timeout; ignored without it)")


def pytest_report_header(config):
    if not _have_timeout(config.pluginmanager):
        return ["pytest-timeout is not installed: per-test timeouts are OFF "
                "(pip install -e '.[test]')"]
    return [f"per-test timeout: {config.getini('timeout')} s "
            f"({config.getini('timeout_method')})"]


# --------------------------------------------------------------------------- machine lag
class MachineLag:
    """How late this machine wakes a sleeping thread, measured while the test runs.

    A background thread sleeps ``period_s`` again and again and records how much later than
    asked it woke up. A timing bound in a test can then be relative to what the machine
    actually delivered during that test (``bound + k * lag.worst_s``) instead of assuming an
    idle machine (issue 11: the suite must pass beside a CPU hog). It measures; it never
    loosens a contract on an idle machine, where ``worst_s`` is a fraction of a millisecond.
    """

    def __init__(self, period_s: float = 0.005):
        import threading
        import time

        self._time = time
        self.period_s = period_s
        self.worst_s = 0.0
        self.samples = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="machine-lag", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            t0 = self._time.monotonic()
            self._time.sleep(self.period_s)
            late = self._time.monotonic() - t0 - self.period_s
            self.worst_s = max(self.worst_s, late)
            self.samples += 1

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(1.0)


@pytest.fixture
def machine_lag():
    """A :class:`MachineLag` running for the duration of the test."""
    lag = MachineLag()
    yield lag
    lag.stop()

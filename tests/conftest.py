"""Suite-wide settings (pytest options are in pyproject.toml).

Per-test timeouts come from pytest-timeout (the ``test`` extra). A venv made before it was a
dependency still runs the suite - without timeouts, said in the header - rather than failing
on the unknown ``timeout`` option: ``pip install -e '.[test]'`` brings it.

``python -m pytest -q -n 3 --dist loadgroup`` (the README's test command) runs the suite on
pytest-xdist workers with this suite's scheduler: the CPU tests first on one worker per core,
then the real-time tests on all three (tests/suite_schedule.py says why)."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest
from suite_schedule import BARRIER_KEY, PhasedScheduling, is_realtime, wait_for_barrier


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
    if not config.pluginmanager.has_plugin("xdist"):
        config.addinivalue_line("markers", "xdist_group(name): run on one xdist worker "
                                "(needs pytest-xdist; ignored without it)")
    if _phased(config):      # before xdist's session start hands the workers their input
        config.stash[_BARRIER] = Path(tempfile.mkdtemp(prefix="uam-suite-")) / "cpu-done"
        _CONTROLLER["config"] = config


def _phased(config) -> bool:
    """This process is the xdist controller of a ``--dist loadgroup`` run."""
    return (config.pluginmanager.has_plugin("xdist") and not hasattr(config, "workerinput")
            and bool(config.getoption("numprocesses", None))
            and config.getoption("dist", "no") == "loadgroup")


_BARRIER = pytest.StashKey[Path]()
_CONTROLLER: dict = {}       # the controller's config (pytest_runtest_logreport has none)


def pytest_unconfigure(config):
    barrier = config.stash.get(_BARRIER, None)
    if barrier is not None:
        shutil.rmtree(barrier.parent, ignore_errors=True)
        _CONTROLLER.clear()


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node):
    barrier = node.config.stash.get(_BARRIER, None)
    if barrier is not None:
        node.workerinput[BARRIER_KEY] = str(barrier)


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config, log):
    barrier = config.stash.get(_BARRIER, None)
    return PhasedScheduling(config, log, barrier) if barrier is not None else None


def pytest_collection_modifyitems(config, items):
    for item in items:
        if is_realtime(item.nodeid):
            item.add_marker(pytest.mark.realtime)


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    wait_for_barrier(item.config, item.nodeid)     # before any of the test's fixtures


_FAILURES = pytest.StashKey[int]()


def pytest_runtest_logreport(report):
    """In the controller: once ``-x`` / ``--maxfail`` stops the run, open the barrier, so a
    real-time test waiting there does not hold the shutdown for the barrier's timeout."""
    config = _CONTROLLER.get("config")
    if config is None or report.passed or report.skipped:
        return
    barrier = config.stash.get(_BARRIER, None)
    maxfail = config.getoption("maxfail", 0)
    if barrier is None or not maxfail:
        return
    config.stash[_FAILURES] = config.stash.get(_FAILURES, 0) + 1
    if config.stash[_FAILURES] >= maxfail:
        barrier.touch()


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

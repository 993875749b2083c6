"""Suite-wide settings (pytest options are in pyproject.toml).

Per-test timeouts come from pytest-timeout (the ``test`` extra). A venv made before it was a
dependency still runs the suite - without timeouts, said in the header - rather than failing
on the unknown ``timeout`` option: ``pip install -e '.[test]'`` brings it."""

from __future__ import annotations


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

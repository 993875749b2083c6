"""Run PX4 Flight Review's own plotting code offline on a flight log (ours or PX4's).

Flight Review (github.com/PX4/flight_review, not on PyPI) is a bokeh server app; its
``configured_plots.generate_plots`` builds every plot of a log's page. This script loads a
``.ulg`` the way its ``main.py`` does (``load_ulog_file``, ``PX4ULog``), calls
``generate_plots`` with an empty database entry, and prints the flight-mode changes and the
titles of the plots it made. An exception means Flight Review could not show the log.

Needs a checkout of flight_review and its requirements (bokeh==3.8.2, scipy, pyfftw,
pycryptodome, simplekml, smopy, pyulog) - a separate venv is best::

    python3 -m venv /tmp/fr-venv && /tmp/fr-venv/bin/pip install "bokeh==3.8.2" scipy \\
        pyfftw pycryptodome simplekml smopy pyulog jinja2 requests
    /tmp/fr-venv/bin/python tools/flight_review_check.py --flight-review FR_CHECKOUT LOG.ulg

Nothing is downloaded: Flight Review's fetch of PX4's parameters.xml (for its table of
non-default parameters) is turned off; the plots do not need it.
"""

from __future__ import annotations

import argparse
import os
import sys


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flight-review", required=True, metavar="DIR",
                    help="a flight_review checkout (the folder holding app/plot_app)")
    ap.add_argument("log", metavar="LOG.ulg")
    args = ap.parse_args(argv)
    plot_app = os.path.join(os.path.abspath(args.flight_review), "app", "plot_app")
    log = os.path.abspath(args.log)
    sys.path.insert(0, plot_app)
    os.chdir(plot_app)
    import helper
    from bokeh.io import curdoc

    helper.download_file_maybe = lambda filename, url: 1 if os.path.exists(filename) else 0
    from configured_plots import generate_plots
    from db_entry import DBData
    from helper import get_flight_mode_changes, load_ulog_file
    from pyulog.px4 import PX4ULog

    ulog = load_ulog_file(log)
    px4 = PX4ULog(ulog)
    px4.add_roll_pitch_yaw()

    class _Request:     # what the bokeh server would hand it (it reads the User-Agent)
        headers = {"User-Agent": "flight_review_check"}

    class _Session:
        request = _Request()

    curdoc()._session_context = lambda: _Session()
    plots = generate_plots(ulog, px4, DBData(), None, "", "")
    titles: list[str] = []

    def walk(model) -> None:
        title = getattr(model, "title", None)
        if title is not None and getattr(title, "text", None):
            titles.append(title.text)
        for child in getattr(model, "children", None) or []:
            walk(child[0] if isinstance(child, tuple) else child)

    for p in plots:
        walk(p)
    modes = [int(m) for _, m in get_flight_mode_changes(ulog)]
    info = curdoc().template_variables.get("info_table_html", "")
    print(f"{log}: Flight Review made {len(titles)} plots; nav_state changes {modes}; "
          f"info table {'with' if 'Max Speed' in info else 'without'} max speed")
    for t in titles:
        print(f"  {t}")
    return 0 if titles else 1


if __name__ == "__main__":
    sys.exit(main())

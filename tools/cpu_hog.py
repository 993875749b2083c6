#!/usr/bin/env python3
"""A small, bounded CPU hog: N processes that spin, and stop by themselves.

Used to check that the test suite holds on a loaded machine (issue 11, item 9):

    python tools/cpu_hog.py --procs 1 -- python -m pytest -q     # the suite beside one hog
    python tools/cpu_hog.py --procs 2 --seconds 60                # just load the machine

With a command after ``--`` the hog runs while the command runs (at most ``--seconds``,
default 3600) and the command's exit code is returned; without one it spins for ``--seconds``
(default 60). Every spinner also checks the deadline itself, so even a killed parent leaves
no spinner behind for longer than the duration. Ctrl-C or SIGTERM stops everything.
It is deliberately not niced: the point is to compete with the tests for the CPU.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time

MAX_SECONDS = 4 * 3600.0   # [s] upper bound on any hog run


def spin(deadline_monotonic: float, parent_pid: int) -> None:
    """Burn one core until the deadline, or until the parent is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent decides when to stop
    x = 0
    while True:
        for _ in range(200_000):
            x = (x * 1103515245 + 12345) & 0x7FFFFFFF
        if time.monotonic() >= deadline_monotonic or os.getppid() != parent_pid:
            return


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, command = argv[:i], argv[i + 1:]
    ap = argparse.ArgumentParser(description="bounded CPU hog (see the module docstring)")
    ap.add_argument("--procs", type=int, default=1, help="spinning processes (default 1)")
    ap.add_argument("--seconds", type=float, default=None,
                    help="stop after this long (default 60, or 3600 around a command)")
    args = ap.parse_args(argv)
    if not 1 <= args.procs <= 64:
        ap.error("--procs: expected 1..64")
    seconds = args.seconds if args.seconds is not None else (3600.0 if command else 60.0)
    if not 0.0 < seconds <= MAX_SECONDS:
        ap.error(f"--seconds: expected 0 < s <= {MAX_SECONDS:g}")
    deadline = time.monotonic() + seconds
    ctx = mp.get_context("fork" if hasattr(os, "fork") else "spawn")
    procs = [ctx.Process(target=spin, args=(deadline, os.getpid()), daemon=True)
             for _ in range(args.procs)]
    for p in procs:
        p.start()
    print(f"cpu_hog: {args.procs} spinning process(es) for at most {seconds:g} s "
          f"(pids {[p.pid for p in procs]})", file=sys.stderr, flush=True)

    running: list[subprocess.Popen] = []

    def stop(signum=None, frame=None):
        if signum is not None:
            for c in running:   # SIGTERM to the hog: pass it on to the command too
                if c.poll() is None:
                    c.send_signal(signum)
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(timeout=5)
        if signum is not None:
            raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, stop)
    code = 0
    try:
        if command:
            child = subprocess.Popen(command)
            running.append(child)
            try:
                code = child.wait(timeout=max(deadline - time.monotonic(), 0.0))
            except subprocess.TimeoutExpired:
                print("cpu_hog: the command outlived --seconds; the hog stopped, the command "
                      "goes on", file=sys.stderr, flush=True)
                stop()
                code = child.wait()
            except KeyboardInterrupt:
                child.send_signal(signal.SIGINT)
                code = child.wait()
        else:
            for p in procs:
                p.join(timeout=max(deadline - time.monotonic(), 0.0) + 5.0)
    except KeyboardInterrupt:
        code = 130
    finally:
        stop()
    return code


if __name__ == "__main__":
    sys.exit(main())

"""How ``python -m pytest -q -n 3 --dist loadgroup`` spreads this suite over its workers.

The suite holds two kinds of test, and they must not be mixed on a 2-core machine:

- **CPU tests** (the unit tests, the in-process campaigns) compute: two of them fill the two
  cores, a third would only wait for one.
- **Real-time tests** (the integration tests that fly the simulator on the wall clock, MAVSDK
  and pymavlink over loopback) mostly wait - a flight is ~15 s of wall for ~3 s of CPU - but
  their contracts are timed (the watchdog's Hold within 0.5 s, a failsafe COM_OF_LOSS_T after
  the last setpoint), so when they wake they need a core at once.

So the run has two phases:

1. the CPU phase: CPU tests on at most ``cpu_slots`` workers (one per core), a module (or an
   ``xdist_group``) at a time, so a module-scoped fixture is computed once;
2. the real-time phase: real-time tests on every worker, one test (or one ``xdist_group``,
   e.g. the client corpus) at a time, the groups first (they are the long ones); a group in
   ``RT_WEIGHT`` takes that many workers' places while it runs.

A worker whose last CPU test is running must already be handed its next test (xdist runs a
test only once it knows the one after it), so the real-time phase can be handed out while the
CPU phase ends; a real-time test then waits at the barrier (:func:`wait_for_barrier`, called
from ``pytest_runtest_setup`` before any of its fixtures) until the scheduler has seen every
CPU test complete. A real-time test therefore never shares the cores with a CPU test of the
suite; the other helpers' load and ``tools/cpu_hog.py`` are another matter, and the real-time
tests are written to hold beside them.

Three workers, not four: the real-time phase then flies three things at once, and the client
corpus (five scripts at ``--speed 3``, about one core by itself) takes two places
(``RT_WEIGHT``), so one flight runs beside it. Measured on the shared 2-core machine (five
other helpers at work, load 9-14): with four workers and no weight two timed checks failed
(an orbit radius 4.703 m against < 4.7, telemetry 0.308 s old against 0.3 s); with three
the suite passed at load 9-11; with three beside ``tools/cpu_hog.py`` at load 14, six
timed checks failed, four of them while the corpus flew beside two flights - hence the weight.

The scheduler keeps ``--dist loadgroup``'s contract (tests of one ``xdist_group`` run on one
worker); without ``--dist loadgroup`` xdist schedules as usual and this module is unused.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from pathlib import Path

import pytest

# Integration modules that compute rather than wait: in-process campaigns on worker
# processes. Everything else under tests/integration/ runs on the wall clock.
CPU_INTEGRATION_MODULES = frozenset({
    "tests/integration/test_campaign_run.py",
    "tests/integration/test_campaign_ray.py",
})

# Real-time groups that load the machine like several flights: the client corpus flies five
# scripts at --speed 3 at once (about one core), so it counts as two of the workers' places;
# the both-ways test flies at --speed 2 (sim and loop twice as often: two flights' load). In a
# fresh-clone CI run at weight 1 (other real-time tests beside it) its MAVLink flight came out 8 % worse
# on every axis than on a quiet host (z 39.2 against 35.9-36.0 mm, tolerance 2.0 mm).
RT_WEIGHT = {"clients_corpus": 2, "both_ways": 2}

BARRIER_KEY = "uam_realtime_barrier"       # workerinput key: the file that opens phase 2
BARRIER_TIMEOUT_S = 240.0                  # [s] a CPU phase that never ends fails the test


def is_realtime(nodeid: str) -> bool:
    """True for a test that runs on the wall clock (see the module docstring)."""
    module = nodeid.split("::", 1)[0]
    return module.startswith("tests/integration/") and module not in CPU_INTEGRATION_MODULES


def wait_for_barrier(config: pytest.Config, nodeid: str) -> None:
    """In an xdist worker of this scheduler: hold a real-time test until the CPU phase is
    over (the controller creates the barrier file). Elsewhere: return at once."""
    workerinput = getattr(config, "workerinput", None)
    path = workerinput.get(BARRIER_KEY) if workerinput else None
    if not path or not is_realtime(nodeid):
        return
    deadline = time.monotonic() + BARRIER_TIMEOUT_S
    while not os.path.exists(path):
        if time.monotonic() > deadline:
            pytest.fail(f"the CPU phase did not end within {BARRIER_TIMEOUT_S:g} s "
                        f"(barrier {path})", pytrace=False)
        time.sleep(0.05)


class PhasedScheduling:
    """xdist scheduler: the CPU phase, then the real-time phase (module docstring).

    Implements xdist's ``Scheduling`` protocol (``xdist/scheduler/protocol.py``); like
    ``LoadScheduling`` it keeps each worker two tests ahead (the running one and the next)
    and shuts a worker down when nothing is left for it."""

    def __init__(self, config: pytest.Config | None, log, barrier: Path, *,
                 cpu_slots: int | None = None, numnodes: int | None = None):
        if numnodes is None:
            from xdist.workermanage import parse_tx_spec_config

            numnodes = len(parse_tx_spec_config(config))
        self.numnodes = numnodes
        self.config = config
        self.log = log.phasedsched if log is not None else (lambda *a: None)
        self.barrier = barrier
        self.cpu_slots = max(1, cpu_slots or os.cpu_count() or 1)
        self.node2collection: dict = {}
        self.node2groups: dict = {}
        self.node2pending: dict = {}
        self.collection: list[str] | None = None
        self.cpu_queue: list[list[int]] = []      # chunks (lists of indices) not yet sent
        self.rt_queue: list[list[int]] = []
        self.cpu_left: set[int] = set()           # CPU tests not completed yet
        self.cpu_nodes: list = []                  # the workers of the CPU phase
        self.groups: list[str | None] = []
        self.rt_indices: set[int] = set()
        self.heavy: set[int] = set()               # first tests of RT_WEIGHT groups

    # ------------------------------------------------------------------ protocol
    @property
    def nodes(self) -> list:
        return list(self.node2pending)

    @property
    def collection_is_completed(self) -> bool:
        return len(self.node2collection) >= self.numnodes

    @property
    def tests_finished(self) -> bool:
        if not self.collection_is_completed or self.collection is None:
            return False
        if self.cpu_queue or self.rt_queue:
            return False
        return all(len(p) < 2 for p in self.node2pending.values())

    @property
    def has_pending(self) -> bool:
        return bool(self.cpu_queue or self.rt_queue
                    or any(self.node2pending.values()))

    def add_node(self, node) -> None:
        assert node not in self.node2pending
        self.node2pending[node] = []

    def add_node_collection(self, node, collection: Sequence[str],
                            group_names: Sequence[str | None] | None = None) -> None:
        assert node in self.node2pending
        if self.collection is not None:           # a replacement for a crashed worker
            if list(collection) != self.collection:
                self.log("a replacement worker collected other tests; not using it")
                return
        self.node2collection[node] = list(collection)
        self.node2groups[node] = list(group_names) if group_names else [None] * len(collection)

    def mark_test_complete(self, node, item_index: int, duration: float = 0) -> None:
        self.node2pending[node].remove(item_index)
        self._done(item_index)
        self._fill_all()

    def mark_test_pending(self, item: str) -> None:
        assert self.collection is not None
        index = self.collection.index(item)
        queue = self.rt_queue if is_realtime(item) else self.cpu_queue
        queue.insert(0, [index])
        self._fill_all()

    def remove_pending_tests_from_node(self, node, indices: Sequence[int]) -> None:
        """Part of xdist's protocol for work stealing: DSession calls it only when a worker
        answers a "steal" request, which only WorkStealingScheduling sends - never this
        scheduler. Reaching it would mean xdist changed its protocol: fail loudly."""
        raise NotImplementedError("this scheduler never steals tests")

    def remove_node(self, node) -> str | None:
        pending = self.node2pending.pop(node)
        if node in self.cpu_nodes:
            self.cpu_nodes.remove(node)
        if not pending:
            self._fill_all()
            return None
        assert self.collection is not None
        crashed = pending.pop(0)
        self._done(crashed)                       # reported as failed by xdist
        # handed out again, at the front: a group (or the CPU tests) as one chunk
        chunks: dict = {}
        for index in pending:
            rt = index in self.rt_indices
            key = (rt, self.groups[index] if (self.groups[index] or not rt) else index)
            chunks.setdefault(key, []).append(index)
        for (rt, _), chunk in reversed(list(chunks.items())):
            (self.rt_queue if rt else self.cpu_queue).insert(0, chunk)
        self._fill_all()
        return self.collection[crashed]

    def schedule(self) -> None:
        assert self.collection_is_completed
        if self.collection is not None:
            self._fill_all()
            return
        collections = list(self.node2collection.values())
        if any(c != collections[0] for c in collections[1:]):
            self.log("**Different tests collected, aborting run**")
            return
        self.collection = collections[0]
        groups = next(iter(self.node2groups.values()))
        self._make_queues(self.collection, groups)
        self.cpu_nodes = self.nodes[:self.cpu_slots]
        self.log(f"CPU phase: {len(self.cpu_left)} tests on {len(self.cpu_nodes)} workers; "
                 f"real-time phase: {sum(map(len, self.rt_queue))} tests on all")
        self._fill_all()

    # ------------------------------------------------------------------ internals
    def _make_queues(self, collection: list[str], groups: list[str | None]) -> None:
        """CPU chunks: a group or a module each, in collection order. Real-time chunks: the
        groups first, then each test on its own."""
        self.groups = list(groups)
        cpu_chunks: dict[str, list[int]] = {}
        rt_groups: dict[str, list[int]] = {}
        rt_single: list[list[int]] = []
        for index, (nodeid, group) in enumerate(zip(collection, groups, strict=True)):
            if is_realtime(nodeid):
                self.rt_indices.add(index)
                if group is not None:
                    rt_groups.setdefault(group, []).append(index)
                else:
                    rt_single.append([index])
            else:
                key = f"group:{group}" if group is not None else nodeid.split("::", 1)[0]
                cpu_chunks.setdefault(key, []).append(index)
                self.cpu_left.add(index)
        self.cpu_queue = list(cpu_chunks.values())
        self.rt_queue = list(rt_groups.values()) + rt_single
        self.heavy = {chunk[0] for group, chunk in rt_groups.items() if group in RT_WEIGHT}
        if not self.cpu_left:
            self._open_barrier()

    def _done(self, index: int) -> None:
        if index in self.cpu_left:
            self.cpu_left.discard(index)
            if not self.cpu_left:
                self._open_barrier()

    def _open_barrier(self) -> None:
        self.barrier.touch()
        self.log("CPU phase over: real-time tests may start")

    def _weight(self, indices) -> int:
        """A group's weight is its first test's (that one's set-up flies the whole group:
        the corpus's module fixture); the tests after it only read records."""
        return max((RT_WEIGHT.get(self.groups[i], 1) if i in self.heavy else 1
                    for i in indices), default=0)

    def _take_rt(self, node) -> list[int] | None:
        """The first real-time chunk that fits beside what the other workers hold (their
        heaviest chunk each, ``RT_WEIGHT``) within one unit per worker. A worker that holds
        holds a CPU test must get a next one whatever it weighs: xdist starts a test only once
        the worker knows the one after it, and the barrier waits for every CPU test. One that
        holds only a real-time test may wait (that test then waits unstarted)."""
        held = sum(self._weight([i for i in p if i in self.rt_indices])
                   for n, p in self.node2pending.items()
                   if n is not node and (len(p) >= 2 or n.shutting_down))   # running
        mine = self._weight([i for i in self.node2pending[node] if i in self.rt_indices])
        for k, chunk in enumerate(self.rt_queue):
            if held + max(mine, self._weight(chunk)) <= len(self.node2pending):
                return self.rt_queue.pop(k)
        if any(i not in self.rt_indices for i in self.node2pending[node]):
            return self.rt_queue.pop(0)
        return None

    def _fill_all(self) -> None:
        if self.collection is None:
            return
        for node in self.nodes:
            self._fill(node)

    def _fill(self, node) -> None:
        if node.shutting_down:
            return
        pending = self.node2pending[node]
        while len(pending) < 2:
            if self.cpu_queue:
                if node not in self.cpu_nodes:
                    return                        # idle until the real-time phase
                chunk = self.cpu_queue.pop(0)
            elif self.rt_queue:
                chunk = self._take_rt(node)
                if chunk is None:
                    return                        # the heavy group leaves no room now
            else:
                if not self.cpu_queue and not self.rt_queue:
                    node.shutdown()
                return
            pending.extend(chunk)
            node.send_runtest_some(chunk)

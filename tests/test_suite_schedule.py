"""The suite's xdist scheduler (tests/suite_schedule.py), driven the way xdist drives it.

A fake worker runs the head of its queue only once it knows the test after it (or has been
told to shut down), as xdist's worker does; a real-time test waits while the barrier file is
missing, as ``pytest_runtest_setup`` makes it. Checked: CPU tests run on one worker per core
only, no real-time test starts before every CPU test has completed, an ``xdist_group`` stays
on one worker, nothing deadlocks, every test runs exactly once, a crashed worker's tests are
handed out again.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from suite_schedule import PhasedScheduling, is_realtime


class FakeNode:
    def __init__(self, name: str):
        self.name = name
        self.shutting_down = False
        self.sent: list[int] = []

    def send_runtest_some(self, indices) -> None:
        self.sent.extend(indices)

    def shutdown(self) -> None:
        self.shutting_down = True

    def __repr__(self) -> str:
        return self.name


CPU = [f"tests/unit/test_a.py::test_{i}" for i in range(5)] + \
      [f"tests/unit/test_b.py::test_{i}" for i in range(3)] + \
      ["tests/integration/test_campaign_run.py::test_campaign"]
RT = [f"tests/integration/test_fly.py::test_{i}" for i in range(12)] + \
     [f"tests/integration/test_clients_corpus.py::test_{i}" for i in range(4)]


def make(tmp_path, collection, groups=None, nodes=3, cpu_slots=2):
    barrier = tmp_path / "cpu-done"
    sched = PhasedScheduling(None, None, barrier, cpu_slots=cpu_slots, numnodes=nodes)
    workers = [FakeNode(f"gw{i}") for i in range(nodes)]
    for w in workers:
        sched.add_node(w)
    for w in workers:
        sched.add_node_collection(w, collection, groups)
    assert sched.collection_is_completed
    sched.schedule()
    return sched, workers, barrier


def drive(sched, workers, barrier, collection, crash_at: int | None = None):
    """Run the fake workers to the end, one test start at a time; returns (started:
    [(seq, node, nodeid)], seq at which the barrier opened)."""
    started: list = []
    barrier_seq = 0 if barrier.exists() else None
    grouped = [i for i, g in enumerate(sched.groups) if g == "clients_corpus"]
    heavy = grouped[0] if grouped else None
    while sched.has_pending:
        progressed = False
        for w in list(sched.nodes):
            queue = sched.node2pending[w]
            if not queue or not (len(queue) >= 2 or w.shutting_down):
                continue                          # xdist: waits for the next test
            head = queue[0]
            if is_realtime(collection[head]) and not barrier.exists():
                continue                          # held at the barrier
            # what runs at once: the corpus group's first test (its module fixture flies
            # every script) counts as two workers' places
            heads = [sched.node2pending[x][0] for x in sched.nodes if sched.node2pending[x]
                     and (len(sched.node2pending[x]) >= 2 or x.shutting_down)]
            places = sum(2 if i == heavy else 1 for i in heads
                         if is_realtime(collection[i]))
            assert places <= len(workers), (places, dict(sched.node2pending))
            started.append((len(started) + 1, w, collection[head]))
            if crash_at is not None and len(started) == crash_at:
                crash_at = None
                sched.remove_node(w)
            else:
                sched.mark_test_complete(w, head)
            if barrier_seq is None and barrier.exists():
                barrier_seq = len(started) + 0.5  # after this test, before the next
            progressed = True
            if sched.tests_finished:
                for x in sched.nodes:
                    x.shutdown()                  # what xdist's DSession does then
        assert progressed, f"deadlock: {dict(sched.node2pending)}"
    return started, barrier_seq


def test_cpu_first_on_two_workers_then_real_time_on_all(tmp_path):
    collection = RT[:3] + CPU + RT[3:]           # collection order must not matter
    groups = [("clients_corpus" if "corpus" in n else None) for n in collection]
    sched, workers, barrier = make(tmp_path, collection, groups)
    started, barrier_seq = drive(sched, workers, barrier, collection)
    assert sorted(n for _, _, n in started) == sorted(collection)      # each test once
    cpu = [(s, w) for s, w, n in started if not is_realtime(n)]
    rt = [(s, w, n) for s, w, n in started if is_realtime(n)]
    assert {w.name for _, w in cpu} <= {"gw0", "gw1"}                    # one per core
    assert max(s for s, _ in cpu) < barrier_seq <= min(s for s, _, _ in rt)
    assert len({w.name for _, w, _ in rt}) == 3                          # all workers
    corpus = {w.name for _, w, n in rt if "corpus" in n}
    assert len(corpus) == 1                                              # one worker
    # once the corpus has flown, its worker flies again (it is not left holding its last
    # records check), and so do the others
    last_corpus = max(seq for seq, _, n in rt if "corpus" in n)
    after = [(seq, w.name) for seq, w, n in rt if "corpus" not in n and seq > last_corpus]
    assert corpus <= {w for _, w in after}, (after, corpus)
    # a CPU module is one chunk: test_a's tests ran on one worker, one after the other
    a = [w.name for _, w, n in started if "test_a.py" in n]
    assert len(set(a)) == 1
    assert all(w.shutting_down for w in workers)


def test_only_real_time_tests_open_the_barrier_at_once(tmp_path):
    sched, workers, barrier = make(tmp_path, RT[:4])
    assert barrier.exists()
    started, _ = drive(sched, workers, barrier, RT[:4])
    assert sorted(n for _, _, n in started) == sorted(RT[:4])


def test_only_cpu_tests_run_on_the_cpu_workers_and_shut_the_others_down(tmp_path):
    sched, workers, barrier = make(tmp_path, CPU, nodes=3, cpu_slots=2)
    started, barrier_seq = drive(sched, workers, barrier, CPU)
    assert sorted(n for _, _, n in started) == sorted(CPU)
    assert {w.name for _, w, _ in started} <= {"gw0", "gw1"}
    assert barrier_seq is not None and workers[2].sent == []


def test_a_crashed_worker_s_tests_are_handed_out_again(tmp_path):
    collection = CPU + RT
    sched, workers, barrier = make(tmp_path, collection)
    started, barrier_seq = drive(sched, workers, barrier, collection, crash_at=2)
    crashed = started[1]
    ran = [n for _, _, n in started]
    # the crashed test is reported by xdist (not re-run); every other test ran once
    assert sorted(n for n in ran if n != crashed[2]) == sorted(
        n for n in collection if n != crashed[2])
    assert barrier_seq is not None                 # the crash did not hold phase 2


def test_a_replacement_worker_with_another_collection_is_not_used(tmp_path):
    sched, workers, barrier = make(tmp_path, CPU)
    extra = FakeNode("gw9")
    sched.add_node(extra)
    sched.add_node_collection(extra, CPU[:-1])
    assert extra not in sched.node2collection


@pytest.mark.parametrize("nodeid, realtime", [
    ("tests/integration/test_fly_failsafes.py::test_x", True),
    ("tests/integration/test_clients_corpus.py::test_grpc_orbit", True),
    ("tests/integration/test_campaign_run.py::test_x", False),
    ("tests/integration/test_campaign_ray.py::test_x", False),
    ("tests/unit/test_sim_physics.py::test_x", False),
    ("tests/test_suite_schedule.py::test_x", False),
])
def test_which_tests_run_on_the_wall_clock(nodeid, realtime):
    assert is_realtime(nodeid) is realtime


# ------------------------------------------------------------------ end to end, real xdist
TINY_CPU = '''
import json, os, time
def _log(kind, t0):
    with open(os.environ["UAM_SCHED_LOG"], "a") as f:
        f.write(json.dumps([kind, os.environ.get("PYTEST_XDIST_WORKER"), t0, time.time()]) + "\\n")
'''


def _tiny_suite(tmp_path, fail_cpu: bool = False):
    """A copy of the suite's conftest and scheduler with 6 CPU and 6 real-time tests."""
    here = Path(__file__).resolve().parent
    root = tmp_path / "proj"
    (root / "tests" / "unit").mkdir(parents=True)
    (root / "tests" / "integration").mkdir()
    (root / "pytest.ini").write_text("[pytest]\ntestpaths = tests\naddopts = -p no:cacheprovider"
                                     "\nmarkers =\n    realtime: wall clock\n")
    for name in ("conftest.py", "suite_schedule.py"):
        shutil.copy(here / name, root / "tests" / name)
    body = TINY_CPU + "".join(
        f"\ndef test_cpu_{i}():\n    t0 = time.time(); time.sleep(0.4); _log('cpu', t0)\n"
        + ("    assert False\n" if fail_cpu and i == 0 else "") for i in range(6))
    (root / "tests" / "unit" / "test_cpu.py").write_text(body)
    body = TINY_CPU + "".join(
        f"\ndef test_rt_{i}():\n    t0 = time.time(); time.sleep(0.3); _log('rt', t0)\n"
        for i in range(6))
    (root / "tests" / "integration" / "test_rt.py").write_text(body)
    return root


def _run_tiny(root, *args):
    log = root / "sched.log"
    env = dict(os.environ, UAM_SCHED_LOG=str(log))
    env.pop("PYTEST_XDIST_WORKER", None)
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "3", "--dist",
                           "loadgroup", *args], cwd=root, env=env, capture_output=True,
                          text=True, timeout=120)
    rows = [json.loads(x) for x in log.read_text().splitlines()] if log.exists() else []
    return proc, rows, time.monotonic() - t0


def test_under_real_xdist_no_real_time_test_starts_before_the_last_cpu_test_ends(tmp_path):
    pytest.importorskip("xdist")
    proc, rows, _ = _run_tiny(_tiny_suite(tmp_path))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "12 passed" in proc.stdout
    cpu = [r for r in rows if r[0] == "cpu"]
    rt = [r for r in rows if r[0] == "rt"]
    assert len(cpu) == len(rt) == 6
    assert max(r[3] for r in cpu) <= min(r[2] for r in rt)
    assert len({r[1] for r in cpu}) <= min(2, os.cpu_count() or 1)   # one worker per core
    assert len({r[1] for r in rt}) >= 2                                # the flights overlap


def test_under_real_xdist_a_stop_on_failure_does_not_wait_at_the_barrier(tmp_path):
    pytest.importorskip("xdist")
    proc, rows, wall_s = _run_tiny(_tiny_suite(tmp_path, fail_cpu=True), "-x")
    assert proc.returncode in (1, 2), proc.stdout + proc.stderr   # 2: xdist's Interrupted
    assert "1 failed" in proc.stdout
    assert wall_s < 60.0, f"the stopped run took {wall_s:.0f} s"      # barrier: 240 s

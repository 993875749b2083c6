#!/usr/bin/env python3
"""Mutation testing of the control laws and the model (issue 15 item 6), with cosmic-ray.

    nice -n 10 python tools/mutation.py [--sample N] [--seed S] [--workers W] [--json PATH]
    nice -n 10 python tools/mutation.py --rerun PREVIOUS.json --json NEW.json
    python tools/mutation.py --mutant uam_offboard/control/kernels.py:83 [--operator OP]

What it does:
1. copies the tree (``uam_offboard/``, ``tests/``, ``pyproject.toml``, ``vehicles/``, ...)
   into one temporary directory per worker: a mutant is written into a copy, never into the
   working tree;
2. enumerates cosmic-ray's mutants of ``uam_offboard/control`` and ``uam_offboard/model``
   (without ``model/_generated.py``, which tools/gen_model.py writes and test_model.py
   compares to an independent transcription, and without ``model/cli.py``, print-only glue);
3. keeps the operators that change arithmetic, comparisons, constants, logic and control
   flow (``KEPT_OPERATORS``); drops the ones that cannot say anything here: bitwise
   operators on floats (TypeError at once: counting them would inflate the ratio), identity
   comparisons (``is``) of numbers, and any change on a decorator line
   (``@njit(cache=True, nogil=True)`` is a no-op under ``NUMBA_DISABLE_JIT``, and cache/nogil
   change no result with the JIT either: equivalent mutants);
4. draws a uniform random sample of ``--sample`` of those mutants (fixed seed; 0 = all;
   ``--only FILE`` restricts the population to some files, ``--function NAME`` to some of
   their functions) and runs, on ``--workers``
   copies in parallel, each mutant against the unit tests that can see its module
   (``TESTS_FOR``) under ``NUMBA_DISABLE_JIT=1`` (a jitted mutant would recompile for every
   run), fastest test first (a small plugin sorts them by the baseline's junit durations),
   ``pytest -x`` so that the first
   failure ends the run; a mutant whose tests run past the timeout (its subset's baseline
   time x 4 + 30 s, or ``--timeout``) is stopped with its process group and counted as
   killed by timeout, separately;
5. prints the kill ratio with its 95 % Wilson interval, the test that killed each mutant and
   every survivor (file, line, operator, source line); ``--json`` writes every result.

``--rerun PREVIOUS.json`` re-runs that run's survivors against today's tests and reports the
same sample's ratio (tests are only added, so a mutant killed before stays killed; the
code under test must be the same, which the tool checks by the mutated line's text).
``--mutant FILE:LINE`` runs every kept mutant of that line (``--operator`` narrows it) and
prints its diff and the test that killed it: the check that a new test kills its target.

A baseline run of the subset on the unmutated copy must pass first.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import math
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODULES = ["uam_offboard/control", "uam_offboard/model"]
EXCLUDED = ["uam_offboard/model/_generated.py", "uam_offboard/model/cli.py"]
_EQ = "tests/unit/test_control_equations.py"
_MUT = "tests/unit/test_mutants_*.py"      # globbed in the copy
TESTS = [
    _EQ, _MUT,
    "tests/unit/test_control_docs_tables.py",
    "tests/unit/test_control_kernels_layout.py",
    "tests/unit/test_control.py",
    "tests/unit/test_control_attitude.py",
    "tests/unit/test_model.py",
]
_STUDY_DIST = ["tests/unit/test_study.py::test_disturbance_reading_of_eq_39_40",
               "tests/unit/test_study.py::test_disturbances_live_with_the_model_and_the_old_path_reexports_them"]
# the fast tests of the braking rule (control/config.py, approach_accel_rule) and of the
# compiled flight-core helpers (control/fused.py); their study and whole-flight tests take
# minutes under NUMBA_DISABLE_JIT and are left to the suite
_SS2 = "tests/unit/test_ss2_approach_rule.py::"
_SS2_RULE = [_SS2 + n for n in (
    "test_eq39_bound_is_the_models_disturbance_on_every_axis",
    "test_upward_disturbance_is_the_sign_that_lowers_the_thrust",
    "test_constant_is_the_worst_case_rule_from_table_1_the_tilt_limit_and_eq39",
    "test_rule_is_the_worst_corner_of_the_disturbance_box", "test_rule_edge_values",
    "test_rule_rejects_bad_input", "test_rule_takes_inputs_just_inside_its_bounds",
    "test_rule_refuses_infeasible_cases_with_the_reason",
    "test_the_extractions_tilt_limit_passes_the_worst_case_force_at_the_rule_and_cuts_it_above")]
_SC = "tests/unit/test_speed_core.py::"
_SPEED_CORE = [_SC + n for n in (
    "test_state_from_telemetry_equals_the_numpy_conversion",
    "test_state_from_telemetry_takes_lists_and_odd_states",
    "test_the_compiled_state_path_itself_is_taken_and_equals_numpy",
    "test_the_compiled_quaternion_equals_rotations")]
# the tests that can see a mutant of each module (a module not listed gets all of TESTS)
TESTS_FOR = {
    "uam_offboard/model/disturbances.py": [_EQ, _MUT, *_STUDY_DIST],
    "uam_offboard/model/reference.py": [_EQ, _MUT, "tests/unit/test_model.py"],
    "uam_offboard/model/params.py": [_EQ, _MUT, "tests/unit/test_control_docs_tables.py",
                                     "tests/unit/test_model.py"],
    "uam_offboard/model/propulsion.py": [_EQ, _MUT, "tests/unit/test_control_attitude.py"],
    "uam_offboard/control/config.py": [_EQ, _MUT, "tests/unit/test_control_docs_tables.py",
                                       "tests/unit/test_control_kernels_layout.py",
                                       "tests/unit/test_control.py", *_SS2_RULE],
    "uam_offboard/control/fused.py": [*TESTS, *_SPEED_CORE],
    "uam_offboard/control/thrust.py": [_EQ, _MUT, "tests/unit/test_control.py"],
    "uam_offboard/control/attitude.py": [_EQ, _MUT, "tests/unit/test_control_attitude.py"],
    "uam_offboard/control/kernels.py": [_EQ, _MUT, "tests/unit/test_control_kernels_layout.py",
                                        "tests/unit/test_control.py",
                                        "tests/unit/test_control_attitude.py"],
    "uam_offboard/model/plant.py": [_EQ, _MUT, "tests/unit/test_model.py",
                                    "tests/unit/test_control.py",
                                    "tests/unit/test_control_attitude.py"],
}
# deselected: 60 s of swing under the interpreter (test_model.py has a 5 s version)
DESELECT = ["tests/unit/test_model.py::test_swing_clip_events_conserve_momentum_of_the_free_body",
            # three closed loops stay (one per law family); the other five repeat them
            *[f"tests/unit/test_control.py::test_closed_loop_converges_and_lyapunov_decreases[{c}]"
              for c in ("ngftsm-full", "sm-full", "smpid-full", "ngftsm-underactuated",
                        "sm-underactuated")]]
KEPT_OPERATORS = (
    "core/NumberReplacer",
    "core/ReplaceBinaryOperator_Add_Sub", "core/ReplaceBinaryOperator_Sub_Add",
    "core/ReplaceBinaryOperator_Mul_Div", "core/ReplaceBinaryOperator_Div_Mul",
    "core/ReplaceBinaryOperator_Mul_Add", "core/ReplaceBinaryOperator_Add_Mul",
    "core/ReplaceBinaryOperator_Pow_Mul", "core/ReplaceBinaryOperator_Mod_Mul",
    "core/ReplaceComparisonOperator_",          # all, except the Is/IsNot targets (below)
    "core/ReplaceUnaryOperator_Delete_", "core/ReplaceUnaryOperator_USub_UAdd",
    "core/AddNot", "core/ReplaceAndWithOr", "core/ReplaceOrWithAnd",
    "core/ReplaceTrueWithFalse", "core/ReplaceFalseWithTrue",
    "core/ZeroIterationForLoop", "core/ReplaceBreakWithContinue",
    "core/ReplaceContinueWithBreak", "core/ExceptionReplacer",
)


def _kept(op: str) -> bool:
    if not op.startswith(KEPT_OPERATORS):
        return False
    if op.startswith("core/ReplaceComparisonOperator_") and (op.endswith("_Is")
                                                             or op.endswith("_IsNot")):
        return False
    return True


def _modules() -> list[str]:
    out = []
    for m in MODULES:
        for p in sorted((ROOT / m).glob("*.py")):
            rel = str(p.relative_to(ROOT))
            if rel not in EXCLUDED:
                out.append(rel)
    return out


def enumerate_mutants(files: list[str]) -> tuple[int, list[dict]]:
    """Every mutant cosmic-ray's core operators make of ``files`` (count), and the kept ones,
    in a deterministic order (file, operator, occurrence)."""
    from cosmic_ray.commands.init import _all_work_items

    generated, kept = 0, []
    for rel in files:
        lines = (ROOT / rel).read_text().splitlines()
        for item in _all_work_items([ROOT / rel], {}):
            m = item.mutations[0]
            generated += 1
            src = lines[m.start_pos[0] - 1]
            if not _kept(m.operator_name) or src.lstrip().startswith("@"):
                continue
            kept.append({"file": rel, "operator": m.operator_name, "occurrence": m.occurrence,
                         "line": m.start_pos[0], "col": m.start_pos[1], "source": src.strip()})
    kept.sort(key=lambda d: (d["file"], d["operator"], d["occurrence"]))
    return generated, kept


def in_functions(rel: str, names: list[str]) -> set[int]:
    """The line numbers of the top-level functions or classes ``names`` of module ``rel``."""
    import ast

    lines: set[int] = set()
    for node in ast.parse((ROOT / rel).read_text()).body:
        if getattr(node, "name", None) in names:
            lines.update(range(node.lineno, node.end_lineno + 1))
    return lines


def _copy_tree(dst: Path) -> None:
    ign = shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc", "*.pyc", ".pytest_cache")
    dst.mkdir(parents=True)
    for name in ("uam_offboard", "tests", "vehicles", "missions", "docs"):
        if (ROOT / name).exists():
            shutil.copytree(ROOT / name, dst / name, ignore=ign)
    shutil.copy2(ROOT / "pyproject.toml", dst / "pyproject.toml")
    (dst / "_uam_mutation_order.py").write_text(_ORDER_PLUGIN)


def _expand(tests: list[str], cwd: Path) -> list[str]:
    out = []
    for t in tests:
        if "*" in t:
            out += sorted(str(p.relative_to(cwd)) for p in cwd.glob(t))
        else:
            out.append(t)
    return out


# a pytest plugin written into each copy: runs the collected tests fastest first, by the
# baseline's durations (a test the baseline did not see, e.g. a parameter id a mutant of
# layout.py renamed, runs last); by collection order when there is no baseline
_ORDER_PLUGIN = '''
import json, os
def pytest_collection_modifyitems(session, config, items):
    path = os.environ.get("UAM_MUTATION_DURATIONS")
    if not path or not os.path.exists(path):
        return
    with open(path) as f:
        d = json.load(f)
    items.sort(key=lambda it: d.get(it.nodeid, 1e9))
'''


def _pytest_cmd(args: list[str]) -> list[str]:
    return [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
            "-p", "_uam_mutation_order", "-o", "addopts=", "-o", "console_output_style=classic",
            *args, *[f"--deselect={d}" for d in DESELECT]]


def _env(copy: Path) -> dict:
    return dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=str(copy),
                PYTHONDONTWRITEBYTECODE="1",
                UAM_MUTATION_DURATIONS=str(copy.parent / "durations.json"))


def _run(cmd: list[str], cwd: Path, timeout: float) -> tuple[int | None, str, float]:
    """(returncode or None on timeout, output, seconds); a timed-out run loses its whole
    process group."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, cwd=cwd, env=_env(cwd), stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = p.communicate(timeout=timeout)
        return p.returncode, out, time.perf_counter() - t0
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, _ = p.communicate()
        return None, out, time.perf_counter() - t0


class Plan:
    """The test node ids for each module, fastest first (from the baseline's junit times)."""

    def __init__(self, copy: Path, skip_baseline: bool):
        self.copy = copy
        self.durations: dict[str, float] = {}
        groups = {tuple(TESTS)} | {tuple(v) for v in TESTS_FOR.values()}
        every = list(dict.fromkeys(t for g in groups for t in _expand(list(g), copy)))
        self.baseline_s = 0.0
        if not skip_baseline:
            xml = copy / "baseline.xml"
            rc, out, self.baseline_s = _run(_pytest_cmd([*every, f"--junitxml={xml}"]),
                                            copy, 3600)
            if rc != 0:
                raise SystemExit(f"{out[-3000:]}\nbaseline test run failed on the unmutated copy")
            for tc in ET.parse(xml).getroot().iter("testcase"):
                if tc.find("skipped") is not None:
                    continue
                # junit classname: tests.unit.test_x[.TestClass]
                cls = tc.get("classname", "")
                path, rest = cls.replace(".", "/") + ".py", []
                parts = cls.split(".")
                for cut in range(len(parts), 0, -1):
                    cand = "/".join(parts[:cut]) + ".py"
                    if (copy / cand).exists():
                        path = cand
                        rest = parts[cut:]
                        break
                node = "::".join([path, *rest, tc.get("name")])
                self.durations[node] = float(tc.get("time", 0.0))
            (copy.parent / "durations.json").write_text(json.dumps(self.durations))
            # the ordering plugin is live only from here on: one group must still pass with
            # it (a plugin error would otherwise count every mutant as killed)
            probe = "uam_offboard/model/disturbances.py"
            rc, out, _ = _run(_pytest_cmd(self.tests_for(probe)), copy, 600)
            if rc != 0:
                raise SystemExit(f"{out[-3000:]}\nthe ordered subset of {probe} fails on the "
                                 "unmutated copy")

    def tests_for(self, rel: str) -> list[str]:
        """The pytest arguments for a mutant of ``rel`` (files or node ids; the plugin orders
        the collected tests)."""
        return _expand(TESTS_FOR.get(rel, TESTS), self.copy)

    def time_for(self, rel: str) -> float:
        args = self.tests_for(rel)
        return sum(t for n, t in self.durations.items()
                   if any(n == a or n.startswith(a + "::") or n.startswith(a + "[")
                          for a in args))


_FAILED = re.compile(r"^(?:FAILED|ERROR) (\S+)", re.M)


def run_mutant(m: dict, copy: Path, plan: Plan, timeout: float | None) -> dict:
    from cosmic_ray.mutating import mutate_code
    from cosmic_ray.plugins import get_operator

    path = copy / m["file"]
    original = path.read_text()
    mutated = mutate_code(original, get_operator(m["operator"])(), m["occurrence"])
    res = dict(m)
    if mutated is None:
        res.update(outcome="incompetent", why="no mutation at this occurrence")
        return res
    lim = timeout if timeout else (plan.time_for(m["file"]) * 4 + 30.0 if plan.durations
                                   else 600.0)
    try:
        path.write_text(mutated)
        rc, out, secs = _run(_pytest_cmd(plan.tests_for(m["file"])), copy, lim)
    finally:
        path.write_text(original)
    import difflib
    res["diff"] = "".join(difflib.unified_diff(original.splitlines(True), mutated.splitlines(True),
                                               m["file"], m["file"], n=0))
    res["seconds"] = round(secs, 2)
    if rc is None:
        res.update(outcome="timeout", killed_by=f"timeout after {lim:.0f} s")
    elif rc == 0:
        res["outcome"] = "survived"
    elif rc in (1, 2, 3):   # tests failed / collection or import error / internal error
        hit = _FAILED.search(out)
        res.update(outcome="killed", killed_by=hit.group(1) if hit else f"pytest exit {rc}: "
                   + (out.strip().splitlines() or [""])[-1][:200], tail=out[-400:])
    else:                   # 4 usage error, 5 no tests: the tool's fault, not a verdict
        res.update(outcome="incompetent", why=f"pytest exit {rc}: {out[-300:]}")
    return res


def _wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return 0.0, 1.0
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return c - h, c + h


def _key(r: dict) -> tuple:
    return (r["file"], r["operator"], r["source"], r["col"])


def _changed_lines(diff: str) -> list[str]:
    return [ln[1:].strip() for ln in diff.splitlines()
            if ln.startswith("+") and not ln.startswith("+++")]


def mutated_lines(m: dict) -> list[str]:
    """The lines a mutant writes (its diff's + side, stripped): tells apart the mutants one
    operator makes at one position (NumberReplacer's n + 1 and n - 1)."""
    import difflib

    from cosmic_ray.mutating import mutate_code
    from cosmic_ray.plugins import get_operator

    src = (ROOT / m["file"]).read_text()
    mut = mutate_code(src, get_operator(m["operator"])(), m["occurrence"]) or src
    return _changed_lines("".join(difflib.unified_diff(src.splitlines(True),
                                                       mut.splitlines(True), n=0)))


def summarize(results: list[dict]) -> dict:
    k = sum(r["outcome"] == "killed" for r in results)
    t = sum(r["outcome"] == "timeout" for r in results)
    s = [r for r in results if r["outcome"] == "survived"]
    n = k + t + len(s)
    lo, hi = _wilson(k + t, n)
    per_file: dict[str, list[int]] = {}
    for r in results:
        if r["outcome"] in ("killed", "timeout", "survived"):
            c = per_file.setdefault(r["file"], [0, 0])
            c[0] += r["outcome"] != "survived"
            c[1] += 1
    return {"killed": k, "killed_by_timeout": t, "survived_n": len(s), "n": n,
            "incompetent": sum(r["outcome"] == "incompetent" for r in results),
            "ratio": (k + t) / max(n, 1), "wilson95": [lo, hi], "per_file": per_file}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sample", type=int, default=400, help="mutants to run (0 = all kept)")
    ap.add_argument("--seed", type=int, default=15)
    ap.add_argument("--only", action="append", metavar="FILE",
                    help="draw from these files' mutants only (repeatable)")
    ap.add_argument("--function", action="append", metavar="NAME",
                    help="with --only: draw from the mutants inside these top-level functions "
                         "or classes only (repeatable)")
    ap.add_argument("--workers", type=int, default=2, help="mutants run in parallel")
    ap.add_argument("--timeout", type=float, default=None,
                    help="seconds per mutant (default: its subset's baseline time x 4 + 30; "
                         "600 without a baseline)")
    ap.add_argument("--json", type=Path, help="write every result here")
    ap.add_argument("--budget-s", type=float, default=math.inf,
                    help="stop starting new mutants after this many seconds (they run in random "
                         "order, so the ones run are still a uniform sample)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary copies")
    ap.add_argument("--rerun", type=Path, metavar="JSON",
                    help="re-run a previous --json's survivors against the current tests and "
                         "report that sample's ratio")
    ap.add_argument("--mutant", metavar="FILE:LINE", help="run every kept mutant of that line")
    ap.add_argument("--operator", help="with --mutant: only operators containing this text")
    ap.add_argument("--skip-baseline", action="store_true",
                    help="do not run the unmutated subset first (tests then run in file order)")
    args = ap.parse_args(argv)

    files = _modules()
    if args.only:
        files = [f for f in files if f in args.only]
        if not files:
            ap.error(f"--only: none of {args.only} is a mutated module ({_modules()})")
    previous = None
    if args.mutant:
        f, _, line = args.mutant.rpartition(":")
        files = [f]
    generated, kept = enumerate_mutants(files)
    if args.function:
        inside = {f: in_functions(f, args.function) for f in files}
        kept = [m for m in kept if m["line"] in inside[m["file"]]]
    prior: list[dict] = []
    if args.mutant:
        chosen = [m for m in kept if m["line"] == int(line)
                  and (not args.operator or args.operator in m["operator"])]
        if not chosen:
            ap.error(f"no kept mutant at {args.mutant}")
    elif args.rerun:
        previous = json.loads(args.rerun.read_text())
        by_key: dict[tuple, list[dict]] = {}
        for m in kept:
            by_key.setdefault(_key(m), []).append(m)
        chosen = []
        for r in previous["results"]:
            if r["outcome"] != "survived":
                prior.append(r)
                continue
            # the same mutation: same file, operator, source line, column and mutated text
            # (the line number and occurrence may move with edits elsewhere in the file)
            want = _changed_lines(r.get("diff", ""))
            cands = [c for c in by_key.get(_key(r), []) if mutated_lines(c) == want]
            if not cands:
                raise SystemExit(f"{r['file']}:{r['line']} {r['operator']} ({r['source']}) is "
                                 "not a mutant of today's code: re-measure instead")
            chosen.append(min(cands, key=lambda c: abs(c["line"] - r["line"])))
    elif args.sample <= 0 or args.sample >= len(kept):
        chosen = list(kept)
    else:
        chosen = random.Random(args.seed).sample(kept, args.sample)
    order = list(chosen)
    random.Random(args.seed + 1).shuffle(order)
    print(f"mutants: {generated} generated in {len(files)} files, {len(kept)} with kept "
          f"operators, {len(chosen)} to run (seed {args.seed}, {args.workers} workers)",
          flush=True)

    tmp = Path(tempfile.mkdtemp(prefix="uam-mutation-"))
    try:
        copies = [tmp / f"w{i}" for i in range(max(1, args.workers))]
        for c in copies:
            _copy_tree(c)
        probe = subprocess.run([sys.executable, "-c", "import uam_offboard; print(uam_offboard.__file__)"],
                               cwd=copies[0], env=_env(copies[0]), capture_output=True,
                               text=True).stdout.strip()
        if not probe.startswith(str(copies[0])):
            print(f"the copy does not shadow the installed package: {probe}", file=sys.stderr)
            return 2
        plan = Plan(copies[0], args.skip_baseline or bool(args.mutant))
        print("baseline: skipped" if not plan.durations
              else f"baseline: {len(plan.durations)} tests pass in {plan.baseline_s:.0f} s", flush=True)

        free = list(copies)
        lock = threading.Lock()
        results: list[dict] = []
        t0 = time.perf_counter()

        def job(m: dict) -> dict | None:
            if time.perf_counter() - t0 > args.budget_s:
                return None
            with lock:
                c = free.pop()
            try:
                return run_mutant(m, c, plan, args.timeout)
            finally:
                with lock:
                    free.append(c)

        with cf.ThreadPoolExecutor(len(copies)) as ex:
            for r in ex.map(job, order):
                if r is None:
                    continue
                results.append(r)
                tag = {"killed": "killed by " + r.get("killed_by", ""),
                       "timeout": "KILLED BY TIMEOUT", "survived": "SURVIVED",
                       "incompetent": "incompetent: " + r.get("why", "")[:80]}[r["outcome"]]
                if args.mutant or r["outcome"] != "killed":
                    print(f"  {r['file']}:{r['line']}:{r['col']} {r['operator']} "
                          f"({r.get('seconds', 0):.0f} s) {tag}", flush=True)
                if args.mutant:
                    print(r.get("diff", ""))
                if len(results) % 10 == 0:
                    s = summarize(results)
                    print(f"  {len(results)}/{len(order)} run, {s['killed'] + s['killed_by_timeout']}"
                          f" killed, {s['survived_n']} survived ({time.perf_counter() - t0:.0f} s)",
                          flush=True)
        wall = time.perf_counter() - t0
        allres = prior + results
        s = summarize(allres)
        lo, hi = s["wilson95"]
        what = f"the sample of {args.rerun}, survivors re-run" if args.rerun else "this run"
        print(f"\n{what}: killed {s['killed'] + s['killed_by_timeout']} / {s['n']} = "
              f"{100.0 * s['ratio']:.1f} % (95 % Wilson interval {100 * lo:.1f}-{100 * hi:.1f} %);"
              f" {s['killed_by_timeout']} of them by timeout; {s['incompetent']} incompetent (not "
              f"counted); {len(results)} of {len(order)} run in {wall:.0f} s")
        for f, (k, n) in sorted(s["per_file"].items()):
            print(f"  {f}: {k}/{n}")
        for r in sorted((r for r in allres if r["outcome"] == "survived"),
                        key=lambda r: (r["file"], r["line"])):
            print(f"SURVIVED {r['file']}:{r['line']}:{r['col']} {r['operator']}: {r['source']}")
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps({
                **s, "results": allres, "generated": generated, "kept": len(kept),
                "files": files, "functions": args.function, "seed": args.seed if not previous else previous.get("seed"),
                "sampled": len(chosen) + len(prior), "run": len(results),
                "workers": args.workers, "wall_s": wall,
                "rerun_of": str(args.rerun) if args.rerun else None,
                "command": " ".join(sys.argv)}, indent=1))
        return 0
    finally:
        if args.keep:
            print(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())

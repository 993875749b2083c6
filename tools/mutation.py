#!/usr/bin/env python3
"""Mutation testing of the control laws and the model (issue 15 item 6), with cosmic-ray.

    nice -n 10 python tools/mutation.py [--sample N] [--seed S] [--timeout S] [--json PATH]

What it does:
1. copies the tree (``uam_offboard/``, ``tests/``, ``pyproject.toml``, ``vehicles/``) into a
   temporary directory: cosmic-ray edits the files it mutates in place, so it never runs in
   the working tree;
2. ``cosmic-ray init`` over ``uam_offboard/control`` and ``uam_offboard/model`` (without
   ``model/_generated.py``, which tools/gen_model.py writes and test_model.py compares to an
   independent transcription, and without ``model/cli.py``, print-only glue);
3. keeps the operators that change arithmetic, comparisons, constants, logic and control
   flow (``KEPT_OPERATORS``); drops the ones that cannot say anything here: bitwise
   operators on floats (TypeError at once: counting them would inflate the ratio), identity
   comparisons (``is``) of numbers, and the removal of decorators or any change of their
   arguments (``@njit(cache=True, nogil=True)`` is a no-op under ``NUMBA_DISABLE_JIT``, and
   cache/nogil change no result with the JIT either: equivalent mutants);
4. draws a uniform random sample of ``--sample`` of those mutants (fixed seed; 0 = all) and
   runs the fast test subset (``TESTS``) against each with ``NUMBA_DISABLE_JIT=1`` (a jitted
   mutant would otherwise recompile for every run), the first failure ending the run;
   (only the tests that can see the mutated module, ``TESTS_FOR``);
5. prints the kill ratio with its 95 % Wilson interval and every survivor (file, line,
   operator, source line); ``--json`` writes them.

A baseline run of the subset on the unmutated copy must pass first.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODULES = ["uam_offboard/control", "uam_offboard/model"]
EXCLUDED = ["uam_offboard/model/_generated.py", "uam_offboard/model/cli.py"]
TESTS = [
    "tests/unit/test_control_docs_tables.py",
    "tests/unit/test_control_equations.py",
    "tests/unit/test_control_kernels_layout.py",
    "tests/unit/test_control.py",
    "tests/unit/test_control_attitude.py",
    "tests/unit/test_model.py",
]
# the tests that can see a mutant of each module (the copy is a git repository: the test
# command asks git which file the mutant changed and runs only these, fastest first)
TESTS_FOR = {
    "uam_offboard/model/disturbances.py": [
        "tests/unit/test_study.py::test_disturbance_reading_of_eq_39_40",
        "tests/unit/test_study.py::test_disturbances_live_with_the_model_and_the_old_path_reexports_them"],
    "uam_offboard/model/reference.py": ["tests/unit/test_model.py"],
    "uam_offboard/model/params.py": ["tests/unit/test_control_docs_tables.py",
                                     "tests/unit/test_control_equations.py",
                                     "tests/unit/test_model.py"],
    "uam_offboard/control/config.py": ["tests/unit/test_control_docs_tables.py",
                                       "tests/unit/test_control_equations.py",
                                       "tests/unit/test_control.py"],
    "uam_offboard/control/thrust.py": ["tests/unit/test_control_equations.py",
                                       "tests/unit/test_control.py"],
    "uam_offboard/control/attitude.py": ["tests/unit/test_control_equations.py",
                                         "tests/unit/test_control_attitude.py"],
    "uam_offboard/model/plant.py": ["tests/unit/test_model.py", "tests/unit/test_control.py",
                                    "tests/unit/test_control_attitude.py"],
}
# deselected: 30 s of swing under the interpreter (test_model.py has a 5 s version)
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


def _on_decorator_line(m) -> bool:
    """A mutant of a decorator's arguments (``@njit(cache=True, nogil=True)``): under
    NUMBA_DISABLE_JIT the decorator is a no-op, and with the JIT cache/nogil change neither
    a result nor an exception: equivalent by construction, like RemoveDecorator."""
    try:
        line = (ROOT / m.module_path).read_text().splitlines()[m.start_pos[0] - 1]
    except (OSError, IndexError):
        return False
    return line.lstrip().startswith("@")


def _kept(op: str) -> bool:
    if not op.startswith(KEPT_OPERATORS):
        return False
    if op.startswith("core/ReplaceComparisonOperator_") and (op.endswith("_Is")
                                                             or op.endswith("_IsNot")):
        return False
    return True


def _copy_tree(dst: Path) -> None:
    ign = shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc", "*.pyc", ".pytest_cache")
    for name in ("uam_offboard", "tests", "vehicles", "missions", "docs"):
        if (ROOT / name).exists():
            shutil.copytree(ROOT / name, dst / name, ignore=ign)
    shutil.copy2(ROOT / "pyproject.toml", dst / "pyproject.toml")


def _pytest_args(tests: list[str]) -> list[str]:
    return [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
            "-o", "addopts=", *tests, *[f"--deselect={d}" for d in DESELECT]]


def _test_command() -> str:
    return f"{sys.executable} {Path(__file__).resolve()} --run-tests"


def _run_tests() -> int:
    """The test command of one mutant (cwd = the copy): the subset for the changed file."""
    changed = subprocess.run(["git", "diff", "--name-only"], capture_output=True, text=True,
                             check=True).stdout.split()
    tests = TESTS
    if len(changed) == 1 and changed[0] in TESTS_FOR:
        tests = TESTS_FOR[changed[0]]
    return subprocess.run(_pytest_args(tests)).returncode


def _wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return 0.0, 1.0
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return c - h, c + h


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sample", type=int, default=400, help="mutants to run (0 = all kept)")
    ap.add_argument("--seed", type=int, default=15)
    ap.add_argument("--timeout", type=float, default=120.0, help="seconds per mutant")
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--budget-s", type=float, default=math.inf,
                    help="stop starting new mutants after this many seconds (the ones run so far "
                         "are a uniform sample: they run in random order)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary copy")
    ap.add_argument("--rerun", type=Path, metavar="JSON",
                    help="run only the survivors listed in a previous --json (file, operator, "
                         "occurrence) against the current tests")
    ap.add_argument("--skip-baseline", action="store_true",
                    help="do not run the unmutated subset first (only when it is known to pass)")
    ap.add_argument("--run-tests", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.run_tests:
        return _run_tests()
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import TestOutcome, WorkerOutcome, WorkResult

    tmp = Path(tempfile.mkdtemp(prefix="uam-mutation-"))
    try:
        _copy_tree(tmp)
        git = ["git", "-c", "user.name=mutation", "-c", "user.email=mutation@localhost"]
        subprocess.run(["git", "init", "-q"], cwd=tmp, check=True)
        subprocess.run(["git", "add", "-A"], cwd=tmp, check=True)
        subprocess.run([*git, "commit", "-qm", "unmutated"], cwd=tmp, check=True)
        env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=str(tmp),
                   PYTHONDONTWRITEBYTECODE="1")
        cmd = _test_command()
        cfg = tmp / "cosmic-ray.toml"
        cfg.write_text(
            "[cosmic-ray]\n"
            f"module-path = {json.dumps(MODULES)}\n"
            f"timeout = {args.timeout}\n"
            f"excluded-modules = {json.dumps(EXCLUDED)}\n"
            f"test-command = {json.dumps(cmd)}\n\n"
            "[cosmic-ray.distributor]\nname = \"local\"\n")
        t0 = time.perf_counter()
        base = subprocess.CompletedProcess([], 0, "", "") if args.skip_baseline else subprocess.run(_pytest_args(TESTS + [t for v in TESTS_FOR.values() for t in v
                                                    if t.startswith("tests/unit/test_study")]),
                              cwd=tmp, env=env, capture_output=True, text=True)
        t_base = time.perf_counter() - t0
        probe = subprocess.run([sys.executable, "-c", "import uam_offboard; print(uam_offboard.__file__)"],
                               cwd=tmp, env=env, capture_output=True, text=True).stdout.strip()
        if not probe.startswith(str(tmp)):
            print(f"the copy does not shadow the installed package: {probe}", file=sys.stderr)
            return 2
        if base.returncode != 0:
            print(base.stdout[-3000:], file=sys.stderr)
            print("baseline test run failed on the unmutated copy", file=sys.stderr)
            return 2
        print("baseline: skipped" if args.skip_baseline
              else f"baseline: the subset passes in {t_base:.1f} s ({cmd})")
        session = tmp / "session.sqlite"
        subprocess.run(["cosmic-ray", "init", str(cfg), str(session)], cwd=tmp, env=env,
                       check=True, capture_output=True)
        with use_db(str(session), WorkDB.Mode.open) as db:
            items = list(db.pending_work_items)
            kept = [w for w in items if all(_kept(m.operator_name) and not _on_decorator_line(m)
                                            for m in w.mutations)]
            rng = random.Random(args.seed)
            if args.rerun:
                # matched by file, operator, the mutated line's text and column, so that edits
                # elsewhere in the file (which shift cosmic-ray's occurrence numbers) do not matter
                want = {(v["file"], "core/" + v["operator"], v["source"], v.get("col"))
                        for v in json.loads(args.rerun.read_text())["survived"]}

                def key(m, with_col=True):
                    src = (tmp / m.module_path).read_text().splitlines()[m.start_pos[0] - 1].strip()
                    return (str(m.module_path), m.operator_name, src, m.start_pos[1] if with_col else None)

                chosen = [w for w in kept if any(key(m) in want or key(m, False) in want
                                                 for m in w.mutations)]
            elif args.sample <= 0 or args.sample >= len(kept):
                chosen = kept
            else:
                chosen = rng.sample(kept, args.sample)
            chosen_ids = {w.job_id for w in chosen}
            skip = [w.job_id for w in items if w.job_id not in chosen_ids]
            db.set_multiple_results(skip, WorkResult(output="not in the sample or operator dropped",
                                                     worker_outcome=WorkerOutcome.SKIPPED))
        print(f"mutants: {len(items)} generated, {len(kept)} with kept operators, "
              f"{len(chosen)} sampled (seed {args.seed})", flush=True)
        # run the sample in a random order (so that a run cut by --budget-s is still a
        # uniform sample), each mutant through cosmic-ray's own mutate-test-restore step
        from cosmic_ray.mutating import mutate_and_test

        order = list(chosen)
        rng.shuffle(order)
        os.environ.update(env)
        os.chdir(tmp)
        killed, survived, incompetent, done = 0, [], 0, 0
        t0 = time.perf_counter()
        with use_db(str(session), WorkDB.Mode.open) as db:
            for item in order:
                if time.perf_counter() - t0 > args.budget_s:
                    break
                res = mutate_and_test(item.mutations, cmd, args.timeout)
                db.set_result(item.job_id, res)
                done += 1
                if res.worker_outcome != WorkerOutcome.NORMAL or res.test_outcome == TestOutcome.INCOMPETENT:
                    incompetent += 1
                elif res.test_outcome == TestOutcome.KILLED:
                    killed += 1
                else:
                    m = item.mutations[0]
                    src = (ROOT / m.module_path).read_text().splitlines()[m.start_pos[0] - 1]
                    survived.append({"file": str(m.module_path), "line": m.start_pos[0],
                                     "col": m.start_pos[1],
                                     "operator": m.operator_name.split("/")[-1],
                                     "occurrence": m.occurrence, "source": src.strip(),
                                     "diff": res.diff})
                    print(f"  survived: {m.module_path}:{m.start_pos[0]} {m.operator_name}", flush=True)
                if done % 10 == 0:
                    print(f"  {done}/{len(order)} run, {killed} killed, {len(survived)} survived "
                          f"({time.perf_counter() - t0:.0f} s)", flush=True)
        wall = time.perf_counter() - t0
        os.chdir(ROOT)
        n = killed + len(survived)
        lo, hi = _wilson(killed, n)
        print(f"\nkilled {killed} / {n} = {100.0 * killed / max(n, 1):.1f} % "
              f"(95 % interval {100 * lo:.1f}-{100 * hi:.1f} %); {incompetent} incompetent "
              f"(mutant does not run: not counted); {done} of {len(chosen)} sampled run in {wall:.0f} s")
        for s in sorted(survived, key=lambda s: (s["file"], s["line"])):
            print(f"SURVIVED {s['file']}:{s['line']} {s['operator']}: {s['source']}")
        if args.json:
            args.json.write_text(json.dumps({
                "killed": killed, "survived": survived, "incompetent": incompetent,
                "ratio": killed / max(n, 1), "wilson95": [lo, hi], "sampled": len(chosen),
                "kept": len(kept), "generated": len(items), "seed": args.seed, "run": done,
                "test_command": cmd, "wall_s": wall}, indent=1))
        return 0
    finally:
        if args.keep:
            print(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())

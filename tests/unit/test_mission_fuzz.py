"""Seeded mutation fuzzing of the mission loader (issue 11, item 7): 10,000 cases from the
shipped missions, each ending as a valid mission or as ONE line naming the file. Larger runs:
``python tools/fuzz_missions.py`` (same generator, any seed and count)."""

from __future__ import annotations

import contextlib
import io
import random
from pathlib import Path

import pytest

from uam_offboard.cli import main
from uam_offboard.mission.fuzz import case_seed, check_case, load_seeds, mutate, run_fuzz

ROOT = Path(__file__).resolve().parents[2]
SEEDS = load_seeds(ROOT / "missions")

# the suite's share of the 10,000: typed-layer cases are cheap (~2 ms), text cases pay
# PyYAML's pure-Python parse of a whole commented file (~10-20 ms)
DATA_CASES = 9_400
TEXT_CASES = 600
CHUNKS = 4   # separate tests so a failure shows which range, and per-test timeouts stay small


def _assert_clean(report) -> None:
    msgs = [f"case {c}: {what}\n    {err}" for c, what, err in report.failures]
    assert not msgs, "fuzz failures (replay: python tools/fuzz_missions.py --replay CASE " \
                     "--seed S):\n" + "\n".join(msgs)


@pytest.mark.parametrize("chunk", range(CHUNKS))
def test_fuzz_typed_layer(tmp_path, chunk):
    n = DATA_CASES // CHUNKS
    r = run_fuzz(n, SEEDS, tmp_path, seed=11, start=chunk * n, text_share=0.0)
    _assert_clean(r)
    assert r.cases == n and r.by_kind == {"data": n}
    # the generator reaches both outcomes, and many different refusals
    assert r.valid > n // 50 and r.refused > n // 2
    assert len(r.refusals_by_kind) > 30


@pytest.mark.parametrize("chunk", range(CHUNKS))
def test_fuzz_files_through_the_safe_loader(tmp_path, chunk):
    n = TEXT_CASES // CHUNKS
    r = run_fuzz(n, SEEDS, tmp_path, seed=12, start=chunk * n, text_share=1.0)
    _assert_clean(r)
    assert r.cases == n and r.by_kind == {"text": n}
    assert r.refused > n // 3


def test_fuzz_case_count_is_at_least_ten_thousand():
    assert DATA_CASES + TEXT_CASES >= 10_000


def test_fuzz_cases_through_check_exit_0_or_2_with_one_line(tmp_path):
    """A sample of both kinds through the command itself (exit codes, stderr)."""
    path = tmp_path / "fuzz_case.yaml"
    from uam_offboard.mission.fuzz import _dump

    for i in range(60):
        case = mutate(random.Random(case_seed(13, i)), SEEDS, text_share=0.5)
        text = case.text if case.kind == "text" else _dump(case.data)
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(["check", str(path), "--json"])
        assert code in (0, 2), (i, case.what, err.getvalue())
        if code == 2:
            assert err.getvalue().count("\n") == 1, (i, case.what, err.getvalue())
            assert err.getvalue().startswith(f"uam-offboard check: error: {path}")
        else:
            assert err.getvalue() == "" and '"duration_s"' in out.getvalue()


def test_fuzzer_is_deterministic_and_mutates():
    a = mutate(random.Random(case_seed(5, 77)), SEEDS)
    b = mutate(random.Random(case_seed(5, 77)), SEEDS)
    assert a == b
    texts = {mutate(random.Random(case_seed(5, i)), SEEDS, 1.0).text for i in range(50)}
    assert len(texts - {s.text for s in SEEDS}) >= 45   # a rare mutation is a no-op


def test_oracle_rejects_a_contract_breach(tmp_path, monkeypatch):
    """The oracle itself can fail: a loader that lets an exception escape, or a message that
    does not name the file, is reported."""
    import uam_offboard.mission.fuzz as fuzz
    from uam_offboard.errors import MissionError

    case = mutate(random.Random(1), SEEDS, 0.0)

    def leaky(*args, **kwargs):
        raise TypeError("unhashable type: 'list'")

    monkeypatch.setattr(fuzz, "_build", leaky)
    with pytest.raises(TypeError):
        check_case(case, tmp_path / "x.yaml")
    r = run_fuzz(3, SEEDS, tmp_path, text_share=0.0)
    assert len(r.failures) == 3 and "TypeError" in r.failures[0][2]

    def anonymous(*args, **kwargs):
        raise MissionError(None, "k", "expected x", 1)

    monkeypatch.setattr(fuzz, "_build", anonymous)
    with pytest.raises(AssertionError, match="does not name the file"):
        check_case(case, tmp_path / "x.yaml")

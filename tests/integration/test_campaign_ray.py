"""The Ray path on a local 2-CPU instance: same numbers as the local path, results streamed,
a lost worker's task retried. Skipped when Ray is not installed (pip install -e '.[ray]')."""

from __future__ import annotations

from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason="Ray not installed: pip install -e '.[ray]'")

from uam_offboard.campaign.execute import RESULTS, read_results, run_campaign  # noqa: E402
from uam_offboard.campaign.spec import load_spec  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "campaigns" / "smoke.yaml"
_KEYS = ("mean_abs_error_m", "max_abs_error_m", "convergence_time_s", "robustness_error_m")


def test_ray_matches_local_streams_and_retries_a_lost_worker(tmp_path):
    spec = load_spec(SMOKE)
    local = {r["key"]: r for r in run_campaign(spec, tmp_path / "local", n_runs=3, jobs=1,
                                               quiet=True)}
    marker = tmp_path / "crashed"
    seen = []
    recs = run_campaign(spec, tmp_path / "ray", n_runs=3, ray_address="local", batch_s=0.5,
                        quiet=True, on_record=seen.append,
                        ray_init_kwargs={"num_cpus": 2, "runtime_env": {"env_vars": {
                            "UAM_CAMPAIGN_CRASH_ONCE": str(marker)}}})
    assert not ray.is_initialized()              # the instance we started is shut down
    assert marker.exists()                       # a worker process died mid-task ...
    assert sorted(r["key"] for r in recs) == sorted(local)   # ... and its runs were retried
    lines = read_results(tmp_path / "ray" / RESULTS)
    assert len(lines) == len(local)              # once each
    assert [r["key"] for r in seen] == [r["key"] for r in lines]   # streamed as they came
    for r in recs:
        for k in _KEYS:
            assert r.get(k) == local[r["key"]].get(k), (r["key"], k)


def test_ray_auto_without_a_cluster_is_one_clear_line(tmp_path):
    import os
    import subprocess
    import sys
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    r = subprocess.run([sys.executable, "-m", "uam_offboard", "campaign", str(SMOKE), "--ray",
                        "auto", "--out", str(tmp_path / "o"), "--runs", "1"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 2, r.stderr
    assert "no Ray cluster" in r.stderr and "ray start --head" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr

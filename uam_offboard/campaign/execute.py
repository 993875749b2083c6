"""Running a campaign: local processes (default) or a Ray cluster, results streamed to disk.

The work is a list of :class:`RunSpec`, cut into batches of about ``batch_s`` seconds of CPU
(a few runs each). Either backend hands batches to :func:`~uam_offboard.campaign.adapter.
fly_batch` and yields each record as its batch finishes; :func:`run_campaign` appends every
record to ``runs.jsonl`` as one JSON line, flushed at once, so a killed campaign loses at most
the batches in flight and ``--resume`` flies only the runs whose key is not in the file.

- local: ``concurrent.futures.ProcessPoolExecutor`` with the ``spawn`` start method (safe
  with numba, threads and every OS); ``jobs=1`` flies in this process. A dead worker
  (BrokenProcessPool) gets a fresh pool and its unfinished batches again, up to
  ``max_retries`` times.
- Ray: ``ray.remote(max_retries=...)`` tasks (Ray re-runs the task of a lost worker or node),
  at most two per cluster CPU in flight, collected with ``ray.wait`` as they finish.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import multiprocessing
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from uam_offboard.campaign.spec import CampaignSpec, CampaignSpecError, RunSpec

__all__ = ["run_campaign", "local_results", "ray_results", "batches", "read_results",
           "ResultsFile"]

RESULTS = "runs.jsonl"
META = "campaign.json"
EST_RUN_S = 0.35         # CPU of one 40 s run today (tools/bench.py --only campaign_run)


def batches(runs: list[RunSpec], batch_s: float, est_run_s: float = EST_RUN_S
            ) -> list[list[RunSpec]]:
    n = max(1, int(round(batch_s / est_run_s)))
    return [runs[i:i + n] for i in range(0, len(runs), n)]


# --------------------------------------------------------------------------- results file
def read_results(path: str | Path) -> list[dict]:
    """Every complete record of a results file (a torn last line is skipped)."""
    out = []
    p = Path(path)
    if not p.exists():
        return out
    with p.open("rb") as fh:
        for raw in fh:
            if not raw.endswith(b"\n"):
                break
            try:
                out.append(json.loads(raw))
            except json.JSONDecodeError:
                continue
    return out


class ResultsFile:
    """``runs.jsonl`` in append mode, one flushed line per record."""

    def __init__(self, out_dir: Path, spec: CampaignSpec, *, resume: bool):
        self.dir = out_dir
        self.path = out_dir / RESULTS
        meta_path = out_dir / META
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise CampaignSpecError("--out", None, f"cannot create {out_dir} ({exc})",
                                    has_got=False) from None
        fp = spec.fingerprint()
        self.done: dict[str, dict] = {}
        if self.path.exists() and self.path.stat().st_size > 0:
            if not resume:
                raise CampaignSpecError("--out", None, f"{self.path} already holds results: "
                                        "give --resume to continue it, or another --out",
                                        has_got=False)
            try:
                meta = json.loads(meta_path.read_text())
            except (OSError, json.JSONDecodeError):
                meta = {}
            if meta.get("fingerprint") != fp:
                raise CampaignSpecError(spec.file, None, f"--resume: {self.path} was written "
                                        "by a different campaign (seed, missions, controllers "
                                        "or factors changed); use another --out",
                                        has_got=False)
            self._drop_torn_tail()
            for rec in read_results(self.path):
                self.done[rec["key"]] = rec
        from uam_offboard.campaign.adapter import LOOP_DESCRIPTION
        meta_path.write_text(json.dumps({"name": spec.name, "spec_file": spec.file,
                                         "fingerprint": fp, "seed": spec.seed,
                                         "loop": LOOP_DESCRIPTION}, indent=2))
        self._fh = self.path.open("a", encoding="utf-8")

    def _drop_torn_tail(self) -> None:
        """A record cut by a kill has no newline: cut the file back to the last one."""
        with self.path.open("rb+") as fh:
            data = fh.read()
            end = data.rfind(b"\n") + 1
            if end != len(data):
                fh.truncate(end)

    def write(self, rec: dict) -> None:
        self._fh.write(json.dumps(rec, separators=(",", ":")) + "\n")
        self._fh.flush()
        self.done[rec["key"]] = rec

    def close(self) -> None:
        self._fh.close()


# --------------------------------------------------------------------------- backends
def _worker_init(parent_pid: int) -> None:
    # one worker = one core: keep numpy's BLAS from oversubscribing
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    # a worker never outlives its campaign: if the driver dies (even by SIGKILL), exit
    import threading

    def watch() -> None:
        while True:
            time.sleep(0.5)
            if os.getppid() != parent_pid:
                os._exit(0)
    threading.Thread(target=watch, name="parent-watch", daemon=True).start()
    from uam_offboard.campaign import adapter  # noqa: F401 - load numba's cache once


def _terminate(pool: cf.ProcessPoolExecutor) -> None:
    """Stop the workers now (an interrupted campaign must not leave them flying)."""
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        if proc.is_alive():
            proc.terminate()
    pool.shutdown(wait=True, cancel_futures=True)


def local_results(work: list[list[RunSpec]], jobs: int, *, max_retries: int = 3
                  ) -> Iterator[dict]:
    from uam_offboard.campaign.adapter import fly_batch
    if jobs <= 1:
        for b in work:
            yield from fly_batch(b)
        return
    ctx = multiprocessing.get_context("spawn")
    todo = list(range(len(work)))
    tries = 0
    while todo:
        pool = cf.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx,
                                      initializer=_worker_init, initargs=(os.getpid(),))
        pending: dict[cf.Future, int] = {}
        queue = list(todo)
        broken = False
        finished = False
        try:
            while queue or pending:
                while queue and len(pending) < 2 * jobs:
                    i = queue.pop(0)
                    pending[pool.submit(fly_batch, work[i])] = i
                done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
                for fut in done:
                    i = pending.pop(fut)
                    try:
                        recs = fut.result()
                    except cf.process.BrokenProcessPool:
                        broken = True
                        continue
                    todo.remove(i)
                    yield from recs
                if broken:
                    break
            finished = True
        finally:
            if finished and not broken:
                pool.shutdown(wait=True)
            else:                        # broken, interrupted or the consumer stopped
                _terminate(pool)
        if broken:
            tries += 1
            if tries > max_retries:
                raise RuntimeError(f"campaign: worker processes died {tries} times; "
                                   f"{sum(len(work[i]) for i in todo)} runs not flown")


def ray_results(work: list[list[RunSpec]], address: str | None, *, max_retries: int = 3,
                init_kwargs: dict | None = None) -> Iterator[dict]:
    try:
        import ray
    except ModuleNotFoundError:
        raise CampaignSpecError("--ray", None, "Ray is not installed: pip install -e "
                                "'.[ray]'", has_got=False) from None
    from uam_offboard.campaign.adapter import fly_batch
    started = False
    if not ray.is_initialized():
        kw = dict(init_kwargs or {})
        if address not in (None, "local"):
            kw["address"] = address
        kw.setdefault("log_to_driver", False)
        if "address" not in kw:
            kw.setdefault("include_dashboard", False)
        try:
            ray.init(**kw)
        except ConnectionError as exc:
            first = (str(exc).strip().splitlines() or [""])[0]
            raise CampaignSpecError("--ray", None, f"no Ray cluster at {address!r} ({first}); "
                                    "start one with `ray start --head`, or use --ray local",
                                    has_got=False) from None
        started = True
    try:
        remote = ray.remote(max_retries=max_retries)(fly_batch)
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        queue = list(range(len(work)))
        pending: dict = {}
        while queue or pending:
            while queue and len(pending) < 2 * cpus:
                i = queue.pop(0)
                pending[remote.remote(work[i])] = i
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                pending.pop(ref)
                yield from ray.get(ref)
    finally:
        if started:
            ray.shutdown()


# --------------------------------------------------------------------------- progress
class _Progress:
    """A rich progress bar with ETA and live per-controller medians; silent when stdout is
    not a terminal (or ``quiet``)."""

    def __init__(self, total: int, done: int, enabled: bool):
        self.enabled = enabled
        self.errors: dict[str, list[float]] = {}
        if not enabled:
            return
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )
        self._p = Progress(TextColumn("campaign"), BarColumn(), MofNCompleteColumn(),
                           TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                           TextColumn("{task.description}"), transient=False)
        self._task = self._p.add_task("", total=total, completed=done)
        self._p.start()

    def add(self, rec: dict) -> None:
        if rec.get("mean_error_m") is not None:
            self.errors.setdefault(rec["controller"], []).append(rec["mean_error_m"])
        if not self.enabled:
            return
        import numpy as np
        med = "  ".join(f"{c} {1e3 * float(np.median(v)):.1f}mm"
                        for c, v in self.errors.items())
        self._p.update(self._task, advance=1, description=f"median {med}")

    def close(self) -> None:
        if self.enabled:
            self._p.stop()


# --------------------------------------------------------------------------- entry
def run_campaign(spec: CampaignSpec, out_dir: str | Path, *, n_runs: int | None = None,
                 jobs: int | None = None, ray_address: str | None = None,
                 resume: bool = False, batch_s: float = 3.0, quiet: bool = False,
                 ray_init_kwargs: dict | None = None,
                 on_record: Callable[[dict], None] | None = None) -> list[dict]:
    """Fly every run of ``spec`` not yet in ``out_dir/runs.jsonl``; return all records."""
    out = Path(out_dir)
    rf = ResultsFile(out, spec, resume=resume)
    runs = [r for r in spec.all_runs(n_runs) if r.key not in rf.done]
    work = batches(runs, batch_s)
    jobs = jobs or os.cpu_count() or 1
    show = not quiet and sys.stdout.isatty()
    prog = _Progress(total=len(runs) + len(rf.done), done=len(rf.done), enabled=show)
    for rec in rf.done.values():            # resumed: the medians start from the file
        if rec.get("mean_error_m") is not None:
            prog.errors.setdefault(rec["controller"], []).append(rec["mean_error_m"])
    stream: Iterable[dict]
    if ray_address is not None:
        stream = ray_results(work, ray_address, init_kwargs=ray_init_kwargs)
    else:
        stream = local_results(work, jobs)
    t0 = time.perf_counter()
    try:
        for rec in stream:
            rf.write(rec)
            prog.add(rec)
            if on_record is not None:
                on_record(rec)
    finally:
        prog.close()
        rf.close()
    wanted = {r.key for r in spec.all_runs(n_runs)}
    recs = [r for k, r in rf.done.items() if k in wanted]
    (out / "last_session.json").write_text(json.dumps({
        "flown": len(runs), "wall_s": round(time.perf_counter() - t0, 3),
        "backend": "ray" if ray_address is not None else f"local x{jobs}"}))
    return recs

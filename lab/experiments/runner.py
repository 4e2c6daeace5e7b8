"""Run (experiment, controller, trial) jobs, in parallel processes in lockstep or one by one over Zenoh.

Trial ``k`` of a run with seed ``s`` runs the twin with plant seed ``s + k`` (IMU, load-cell noise) and,
for the disturbance experiment, draws its pushes from ``numpy.random.default_rng(s + k)``.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import logging
import multiprocessing
import os
import queue
from collections.abc import Callable
from dataclasses import dataclass, field

from lab.experiments import disturbance, posture, task
from lab.experiments.schedule import Recording, Window, play
from pcc.geometry import ArmGeometry
from sim.plant import Plant
from topside.config import load_config

EXPERIMENTS = ("posture", "task", "disturbance")
ZERO_OVERHEAD_S = 4.0
"""Virtual seconds of zeroing and settling before the first window (for the progress estimate)."""


@dataclass(frozen=True)
class JobSpec:
    experiment: str
    controller: str
    trial: int
    plant: Plant
    seed: int
    dwell_s: float
    zenoh: bool = False
    postures: tuple[int, ...] | None = None
    """0-based Table I indices (default all)."""
    targets: int | None = None
    """How many task targets (default all)."""
    log_dir: str | None = None
    config_file: str | None = None
    """A topside TOML to run with (its ``[control]`` gains and options, limits ...); None: the defaults."""
    calibrate: bool = False
    """Run ``topside calibrate`` on the twin after zeroing, before the windows."""
    console_port: int | None = None
    """Over Zenoh: also serve ``topside console`` on this web port while the run goes (the demo)."""
    zero_level: bool = False
    """Zero with the vehicle level, then tilt it to the plant's attitude (lab/experiments/vehicle.py)."""

    @property
    def trial_seed(self) -> int:
        return self.seed + self.trial

    @property
    def key(self) -> str:
        return f"{self.controller}/{self.experiment}/trial {self.trial + 1}"


@dataclass
class JobResult:
    spec: JobSpec
    metrics: object
    recording: dict | None = None
    plan: list[Window] = field(default_factory=list)


def plan(spec: JobSpec, geometry: ArmGeometry | None = None) -> list[Window]:
    if spec.experiment == "posture":
        return posture.windows(spec.dwell_s, None if spec.postures is None else list(spec.postures))
    if spec.experiment == "task":
        return task.windows(spec.dwell_s, geometry, spec.targets)
    if spec.experiment == "disturbance":
        return disturbance.windows(disturbance.phase_length_s(spec.dwell_s), spec.trial_seed)
    raise ValueError(f"unknown experiment {spec.experiment!r} (known: {', '.join(EXPERIMENTS)})")


def duration_s(spec: JobSpec) -> float:
    return ZERO_OVERHEAD_S + sum(w.duration_s for w in plan(spec))


def run_job(spec: JobSpec, progress=None, status=None, keep_recording: bool | None = None) -> JobResult:
    """One experiment, one controller, one trial. ``progress(done_s, total_s, label)``; ``status(state,
    label)`` for Zenoh runs (a live status line)."""
    config = load_config(spec.config_file)
    geometry = config.geometry
    windows = plan(spec, geometry)
    plant = dataclasses.replace(spec.plant, seed=spec.trial_seed)
    label = {"text": ""}

    def on_progress(done_s, total_s, text):
        label["text"] = text
        if progress is not None:
            progress(done_s, total_s, text)

    if spec.zenoh:
        from lab.experiments.runner_zenoh import ZenohDriver

        def on_status(state):
            if status is not None:
                status(state, label["text"])

        driver = ZenohDriver(spec.controller, plant, log_dir=spec.log_dir, status=on_status,
                             config_file=spec.config_file, console_port=spec.console_port, calibrate=spec.calibrate,
                             zero_level=spec.zero_level)
    else:
        from lab.experiments.runner_lockstep import LockstepDriver

        driver = LockstepDriver(spec.controller, plant, config, calibrate=spec.calibrate, zero_level=spec.zero_level)
    with driver:
        rec = play(driver, windows, on_progress)
    if spec.experiment == "posture":
        metrics = posture.measure(rec, geometry)
    elif spec.experiment == "task":
        metrics = task.measure(rec, windows)
    else:
        metrics = disturbance.measure(rec)
    keep = spec.trial == 0 if keep_recording is None else keep_recording
    return JobResult(spec, metrics, rec.to_dict() if keep else None, windows)


# -- parallel lockstep ---------------------------------------------------------------------------------------
_queue = None


def _init_worker(q) -> None:
    global _queue
    _queue = q
    logging.getLogger().setLevel(logging.ERROR)


def _worker(spec: JobSpec) -> JobResult:
    def progress(done_s, total_s, text):
        _queue.put((spec.key, done_s, text))

    return run_job(spec, progress)


def default_jobs() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


def run_jobs(specs: list[JobSpec], jobs: int, progress=None, status=None,
             extras: dict[str, Callable[[], object]] | None = None) -> list[JobResult]:
    """Every job; lockstep jobs on ``jobs`` processes, Zenoh jobs one after another in this process.

    ``progress(done_s, total_s, text)`` sums the experiment time done over all jobs. ``extras``: more work
    (picklable callables, such as the disturbance baselines) for the same processes after the jobs; each
    result replaces its callable in the dict.
    """
    extras = extras if extras is not None else {}
    totals = {s.key: duration_s(s) for s in specs}
    total = sum(totals.values())
    done: dict[str, float] = dict.fromkeys(totals, 0.0)

    def report(key, done_s, text):
        done[key] = min(done_s + ZERO_OVERHEAD_S, totals[key])
        if progress is not None:
            progress(sum(done.values()), total, f"{key}: {text}")

    if jobs <= 1 or len(specs) == 1 or any(s.zenoh for s in specs):
        results = []
        for spec in specs:
            results.append(run_job(spec, lambda d, t, text, key=spec.key: report(key, d, text), status))
            done[spec.key] = totals[spec.key]
        for name, work in extras.items():
            extras[name] = work()
        return results
    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue()
    # Longest jobs first keeps both cores busy to the end.
    order = sorted(range(len(specs)), key=lambda i: -totals[specs[i].key])
    results: list[JobResult | None] = [None] * len(specs)
    with concurrent.futures.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_init_worker,
                                                initargs=(q,)) as pool:
        futures = {pool.submit(_worker, specs[i]): i for i in order}
        # Short work last: it fills the second process while the last long job ends.
        extra_futures = {pool.submit(work): name for name, work in extras.items()}
        pending = set(futures) | set(extra_futures)
        while pending:
            finished, pending = concurrent.futures.wait(pending, timeout=0.25)
            while True:
                try:
                    key, d, text = q.get_nowait()
                except queue.Empty:
                    break
                report(key, d, text)
            for f in finished:
                if f in extra_futures:
                    extras[extra_futures[f]] = f.result()
                    continue
                i = futures[f]
                results[i] = f.result()
                report(specs[i].key, totals[specs[i].key], "done")
    return results


def recording_of(result: JobResult) -> Recording | None:
    return None if result.recording is None else Recording.from_dict(result.recording)

"""``topside bench [--quick] [--json FILE]``: every benchmark module in one run, one table.

Runs ``lab.bench.codec``, ``lab.bench.kinematics``, ``lab.bench.loop``, ``lab.bench.twin``,
``lab.bench.bus`` and ``lab.bench.lockstep`` (each ``run(quick)``), prints each figure beside its
baseline or physical bound and its target, and writes the figures as nested JSON (``{"codec": {...},
"kinematics": {...}, "loop": {...}, "twin": {...}, "bus": {...}, "lockstep": {...}, "machine": {...}}``).
A module that fails is reported, its figures are NaN, and the exit status is 1. ``--quick`` keeps the whole
run under a minute.
"""

from __future__ import annotations

import importlib
import json
import math
import os
import platform
import sys
import time
import traceback
from collections.abc import Callable

from lab.yardstick import slowdown, yardstick_s

# Section name in the JSON -> module whose run(quick) gives its figures.
MODULES = {
    "codec": "lab.bench.codec",
    "kinematics": "lab.bench.kinematics",
    "loop": "lab.bench.loop",
    "twin": "lab.bench.twin",
    "bus": "lab.bench.bus",
    "lockstep": "lab.bench.lockstep",
}

# Keys external checks read; each is present in the JSON (NaN if its module failed).
REQUIRED = {
    "codec": ["imu_batch_us_p50", "arm_state_us_p50", "msgpack_baseline_us_p50"],
    "kinematics": ["ik_cold_us_p50", "ik_cold_us_p99", "ik_warm_us_p50", "ik_success_rate", "scipy_ik_us_p50",
                   "scipy_success_rate", "estimation_jacobian_us_p50", "shape_estimation_us_p50",
                   "shape_estimation_us_p99", "estimation_us_p50", "estimation_us_p99"],
    "loop": ["cycle_us_p50", "cycle_us_p99", "cycle_to_goal_us_p50_3", "cycle_to_goal_us_p99_3", "e2e_ms_p50",
             "e2e_ms_p99", "missed_deadlines"],
    "twin": ["realtime_factor", "realtime_factor_beads"],
    "bus": ["servo_cycle_ms_p50", "servo_cycle_ms_p99", "servo_wire_bound_ms", "imu_read_ms_p50",
            "imu_wire_bound_ms"],
    "lockstep": ["experiment_cpu_s_per_virtual_s", "every_sample_cpu_s_per_virtual_s", "speedup"],
}
# ``--smoke``: ``--quick`` with these module options on top, to check that every module runs (its figures
# are then not worth reading): 100 control cycles per arm size, the end-to-end run 3 s instead of 10 and
# without its console run.
SMOKE_OPTIONS = {"loop": {"e2e_s": 3.0, "console": False, "cycles": 100}, "twin": {"sim_seconds": 0.5}}
KEYED = {("loop", "cycle_us_p50"): ("3", "6", "12", "24"), ("loop", "cycle_us_p99"): ("3", "6", "12", "24"),
         ("twin", "realtime_factor"): ("3", "6", "12"), ("twin", "realtime_factor_beads"): ("3", "6", "12")}

BNO055_FUSION_PERIOD_MS = 10.0  # fusion output at 100 Hz (Bosch BNO055 datasheet)
# Zenoh over loopback (this project's Python measurement, 2 processes, 500 Hz paced)
# and section 8 (published Rust anchor).
ZENOH_PY_ONE_WAY_MS_P50, ZENOH_PY_ONE_WAY_MS_P99 = 0.226, 0.707
ZENOH_RUST_ANCHOR_MS = 0.035


def machine_info() -> dict[str, object]:
    import numpy

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cores = os.cpu_count()
    return {"cpu_model": cpu, "cores": cores, "python": platform.python_version(), "numpy": numpy.__version__,
            "os": platform.platform(), "load_avg_1min": os.getloadavg()[0]}


def run_all(quick: bool, *, log: Callable[[str], None] = print, smoke: bool = False) -> tuple[dict, list[str]]:
    """Every module's figures by section, and the errors of the modules that failed."""
    results: dict[str, dict] = {}
    errors: list[str] = []
    yardstick_before_ms = yardstick_s() * 1e3
    for section, module_name in MODULES.items():
        start = time.perf_counter()
        try:
            options = SMOKE_OPTIONS.get(section, {}) if smoke else {}
            results[section] = dict(importlib.import_module(module_name).run(quick or smoke, **options))
        except Exception as exc:  # a failing module must not hide the others' figures
            errors.append(f"{module_name}: {exc!r}")
            log(f"bench: {module_name} failed: {exc!r}\n{traceback.format_exc()}")
            results[section] = {}
        log(f"bench: {module_name} done in {time.perf_counter() - start:.1f} s")
        for key in REQUIRED[section]:
            if key not in results[section]:
                keyed = KEYED.get((section, key))
                results[section][key] = {k: math.nan for k in keyed} if keyed else math.nan
    results["machine"] = machine_info()
    # The machine's speed before and after, beside the figures: shared machines vary ~3x day to day.
    yardstick_after_ms = yardstick_s() * 1e3
    results["machine"].update(yardstick_ms=min(yardstick_before_ms, yardstick_after_ms),
                              yardstick_ms_before=yardstick_before_ms, yardstick_ms_after=yardstick_after_ms)
    return results, errors


def _verdict(ok: bool | None) -> str:
    return "-" if ok is None else ("pass" if ok else "FAIL")


def _lt(a: float, b: float) -> bool | None:
    return None if math.isnan(a) or math.isnan(b) else a < b


def table_rows(r: dict) -> list[tuple[str, str, str, str, str]]:
    """(figure, value, baseline or bound, target, verdict) rows of the table."""
    c, k, lp, tw, b, ls = r["codec"], r["kinematics"], r["loop"], r["twin"], r["bus"], r["lockstep"]
    rows = [
        ("codec ImuBatch encode+decode p50", f"{c['imu_batch_us_p50']:.2f} us",
         f"msgpack + hand check {c['msgpack_baseline_us_p50']:.2f} us", "< 10 us",
         _verdict(_lt(c["imu_batch_us_p50"], 10.0))),
        ("codec ArmState encode+decode p50", f"{c['arm_state_us_p50']:.2f} us",
         f"msgpack + hand check {c.get('msgpack_baseline_arm_state_us_p50', math.nan):.2f} us", "< 10 us",
         _verdict(_lt(c["arm_state_us_p50"], 10.0))),
    ]
    speedup = k["scipy_ik_us_p50"] / k["ik_cold_us_p50"] if k["ik_cold_us_p50"] else math.nan
    equal_success = None if math.isnan(speedup) else k["ik_success_rate"] >= k["scipy_success_rate"]
    rows += [
        ("IK cold start p50 / p99", f"{k['ik_cold_us_p50']:.0f} / {k['ik_cold_us_p99']:.0f} us",
         f"scipy least_squares {k['scipy_ik_us_p50']:.0f} us ({speedup:.1f}x)", ">= 10x faster",
         _verdict(None if math.isnan(speedup) else speedup >= 10.0)),
        ("IK warm start p50", f"{k['ik_warm_us_p50']:.0f} us", "-", "-", "-"),
        ("IK success rate", f"{100 * k['ik_success_rate']:.1f} %", f"scipy {100 * k['scipy_success_rate']:.1f} %",
         ">= scipy", _verdict(equal_success)),
        ("estimation + tendon Jacobian p50", f"{k['estimation_jacobian_us_p50']:.1f} us",
         f"BNO055 fusion period {BNO055_FUSION_PERIOD_MS:g} ms", "-", "-"),
        ("rod shape estimate p50 / p99", f"{k['shape_estimation_us_p50']:.0f} / {k['shape_estimation_us_p99']:.0f} us",
         f"PCC estimate {k['estimation_us_p50']:.0f} / {k['estimation_us_p99']:.0f} us", "-", "-"),
    ]
    p50, p99 = lp["cycle_us_p50"], lp["cycle_us_p99"]
    # The yardstick of the round the 3-segment figures come from (lab/bench/loop.py ROUNDS_3), else the run's.
    yard = lp.get("cycle_yardstick_ms_3", r["machine"].get("yardstick_ms", math.nan))
    bound = 500.0 * slowdown(yard) if not math.isnan(yard) else math.nan
    to_goal = lp.get("cycle_to_goal_us_p50_3", math.nan), lp.get("cycle_to_goal_us_p99_3", math.nan)
    rows.append(("control cycle to goals written, 3 segments p50 / p99", f"{to_goal[0]:.0f} / {to_goal[1]:.0f} us",
                 "the whole cycle below", f"p99 < {bound:.0f} us (500 at a 40 ms yardstick, {yard:.0f} ms here)",
                 _verdict(_lt(to_goal[1], bound))))
    for n in ("3", "6", "12", "24"):
        linear = p99["3"] * int(n) / 3
        if n == "3":
            target, ok = f"p99 < {bound:.0f} us (scaled)", _lt(p99[n], bound)
        elif n == "24":
            target, ok = f"p99 < 8x 3-seg ({8 * p99['3']:.0f} us)", _lt(p99[n], 8 * p99["3"])
        else:
            target, ok = "<= linear", _lt(p99[n], linear)
        rows.append((f"control cycle, {n} segments p50 / p99", f"{p50[n]:.0f} / {p99[n]:.0f} us",
                     f"linear from 3 seg {linear:.0f} us", target, _verdict(ok)))
    rows += [
        ("end to end ImuBatch -> goals p50 / p99", f"{lp['e2e_ms_p50']:.2f} / {lp['e2e_ms_p99']:.2f} ms",
         f"Zenoh Python hop {ZENOH_PY_ONE_WAY_MS_P50:g} / {ZENOH_PY_ONE_WAY_MS_P99:g} ms; "
         f"Rust {ZENOH_RUST_ANCHOR_MS:g} ms",
         "p99 < 3 ms", _verdict(_lt(lp["e2e_ms_p99"], 3.0))),
        ("missed deadlines", f"{lp['missed_deadlines']:g}", f"{lp.get('e2e_duration_s', math.nan):g} s at "
         f"{lp.get('e2e_rate_hz', math.nan):g} Hz; bare sleepers late {lp.get('machine_stalls', math.nan):g} times",
         "0", _verdict(None if math.isnan(lp["missed_deadlines"]) else lp["missed_deadlines"] == 0)),
        ("  of them outside the machine's stalls", f"{lp.get('missed_outside_machine_stalls', math.nan):g}",
         f"worst stall of a bare sleeper {lp.get('machine_stall_ms_max', math.nan):.0f} ms", "0",
         _verdict(None if math.isnan(lp.get("missed_outside_machine_stalls", math.nan))
                  else lp["missed_outside_machine_stalls"] == 0)),
    ]
    con = lp.get("console") or {}
    if con:
        viewer = "a headless Chromium on its page" if con.get("console_browser") else "no browser (none installed)"
        rows += [
            ("end to end with a console serving the arm, p50 / p99",
             f"{con['e2e_ms_p50']:.2f} / {con['e2e_ms_p99']:.2f} ms",
             f"without, same run: {lp['e2e_ms_p50']:.2f} / {lp['e2e_ms_p99']:.2f} ms ({viewer})", "-", "-"),
            ("end to end with the console server alone, p50 / p99",
             f"{lp['console_server']['e2e_ms_p50']:.2f} / {lp['console_server']['e2e_ms_p99']:.2f} ms"
             if lp.get("console_server") else "-",
             "the browser on the operator's own machine, as deployed", "-", "-"),
            ("topside tick with a console serving the arm, p50 / p99",
             f"{con['tick_ms_p50'] * 1e3:.0f} / {con['tick_ms_p99'] * 1e3:.0f} us",
             f"without, same run: {lp['tick_ms_p50'] * 1e3:.0f} / {lp['tick_ms_p99'] * 1e3:.0f} us", "-", "-"),
        ]
    rtf = tw["realtime_factor"]
    for n in ("3", "6", "12"):
        target, ok = (">= 100x", None if math.isnan(rtf[n]) else rtf[n] >= 100.0) if n == "3" else ("-", None)
        rows.append((f"twin, {n} segments (lockstep, 100 Hz)", f"{rtf[n]:.0f}x real time", "1x real time",
                     target, _verdict(ok)))
    beads = tw["realtime_factor_beads"]
    yardstick = tw.get("yardstick_ms", math.nan)
    scale = slowdown(yardstick) if not math.isnan(yardstick) else math.nan
    for n in ("3", "6", "12"):
        scaled = beads[n] * scale
        target, ok = (">= 50x at yardstick <= 40 ms", None if math.isnan(scaled) else scaled >= 50.0) \
            if n == "3" else ("-", None)
        rows.append((f"bead twin, {n} segments (lockstep, 100 Hz)", f"{beads[n]:.0f}x real time",
                     f"PCC twin {rtf[n]:.0f}x; {scaled:.0f}x scaled to the 40 ms yardstick ({yardstick:.0f} ms)",
                     target, _verdict(ok)))
    rows += [
        ("servo cycle (12 goals + state) p50 / p99",
         f"{b['servo_cycle_ms_p50']:.2f} / {b['servo_cycle_ms_p99']:.2f} ms",
         f"wire at 1 Mbit/s {b['servo_wire_bound_ms']:.2f} ms", "-", "-"),
        ("IMU read (3 BNO055 via mux) p50", f"{b['imu_read_ms_p50']:.3f} ms",
         f"wire at 400 kHz {b['imu_wire_bound_ms']:.3f} ms", "-", "-"),
        ("whole system in lockstep, as experiments run it",
         f"{ls['experiment_cpu_s_per_virtual_s']:.3f} CPU s per virtual s",
         f"every sample made {ls['every_sample_cpu_s_per_virtual_s']:.3f} s ({ls['speedup']:.2f}x)", "-", "-"),
    ]
    return rows


def format_table(rows: list[tuple[str, ...]]) -> str:
    header = ("figure", "value", "baseline / bound", "target", "")
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(5)]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip()
             for row in [header, *rows]]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def run_bench_command(args) -> int:
    """The ``topside bench`` subcommand (``args.quick``, ``args.json``)."""
    quick = bool(getattr(args, "quick", False))
    smoke = bool(getattr(args, "smoke", False))
    start = time.perf_counter()
    results, errors = run_all(quick, log=lambda text: print(text, file=sys.stderr, flush=True), smoke=smoke)
    m = results["machine"]
    print(f"topside bench{' --quick' if quick else ''}: {m['cpu_model']}, {m['cores']} cores, Python {m['python']}, "
          f"numpy {m['numpy']}, {m['os']} ({time.perf_counter() - start:.0f} s); yardstick (10^6 additions) "
          f"{m['yardstick_ms_before']:.0f} ms before, {m['yardstick_ms_after']:.0f} ms after")
    print(format_table(table_rows(results)))
    for error in errors:
        print(f"FAILED: {error}")
    path = getattr(args, "json", None)
    if path:
        results["machine"]["bench_seconds"] = time.perf_counter() - start
        results["machine"]["quick"] = quick
        results["machine"]["smoke"] = smoke
        with open(path, "w") as f:
            json.dump(results, f, indent=2, sort_keys=True)
    return 1 if errors else 0

"""Host tools at the scale of a day of data (issue 12): time and peak memory of
`yawkit simulate`, `yawkit evaluate` (every method), `yawkit report` and `yawkit verify`
(of a recording) on logs of 300 s, 1 h, 6 h and 24 h, each as a ratio to the 300 s run
and in samples per second; then the targets, met or missed (exit status 1 when one is
missed, naming it).

    python benchmarks/host_scale.py              # 300 s, 1 h, 6 h, 24 h: about 10 minutes
    python benchmarks/host_scale.py --quick      # a smoke run on 20 s and 60 s logs
    python benchmarks/host_scale.py --durations 300,3600 [--scenario rows] [--seed 2]
    python benchmarks/host_scale.py --durations 86400 --tasks report   # a day's report alone

Every measurement is one child process (the command as a user runs it, `python -m
yawkit.host.cli ...`), started from a small launcher process (a child's ru_maxrss would
otherwise include the memory of the process it was forked from), its peak resident
memory from os.wait4's rusage (ru_maxrss), its time the wall clock around it. evaluate runs with a small wrapper around the same CLI
that also times, inside it, reading the log and each method (run and scored), for the
per-method figures.

The recording verify checks is synthesised, not made through simavr (the virtual kit
runs at about 20x real time: a day would take over an hour): the log's samples through
the fixed-point model (its generated C, codegen/native.py, bit-identical to the model),
encoded as the kit's telemetry frames (vectorised; checked byte for byte against
host/kit/frames.encode_frame on the first frames and a sample of the rest) after the BOOT
frame the firmware sends first (seq 0, NO_SAMPLE, SENSOR_MISSING: it probes the sensor),
written as the raw UART bytes (.bin).

report is run under a cap on its address space (--report-limit-gb, default 8) so that a
day's report cannot take the machine down; over the cap it fails and the table says so.
It runs one method at a time (each estimate scored on every sample, kept only as its
thinned curves, then let go: host/compare/report.py), and its peak is judged against the
same 1 GB as the others (issue 19; it held every method's estimate at once before,
3.2 GB at 24 h; then 1.12 GB, most of it the log as read and the whole-length temporaries
of unwrapping and dead reckoning, now made a chunk at a time).

--tasks runs only some of evaluate, report and verify (simulate always runs: it makes the
log); the targets of those that ran are judged, and the exit status is 1 on a miss.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve()
TASKS = ("simulate", "evaluate", "report", "verify")
DURATIONS = (300.0, 3600.0, 6 * 3600.0, 24 * 3600.0)
QUICK_DURATIONS = (20.0, 60.0)
DAY_S = 24 * 3600.0
GB = 1e9
MB = 1e6
# Targets of issue 12, for the 24 h log.
TODAY_EVALUATE_SPS = 45_000          # evaluate, all methods, before: samples per second
EVALUATE_SPEEDUP = 10.0
OWN_METHOD_SPS = 1_000_000           # each of our methods, inside evaluate
PEAK_LIMIT_BYTES = 1 * GB            # simulate, evaluate, report, verify
OWN_METHODS = ("raw", "hdr", "ehdr", "augmented", "augmented-paper", "augmented-fixed",
               "zaru")


@dataclass
class Run:
    task: str
    duration_s: float
    samples: int
    seconds: float
    peak_bytes: int
    status: int
    note: str = ""

    @property
    def ok(self) -> bool:
        return self.status == 0

    @property
    def samples_per_s(self) -> float:
        return self.samples / self.seconds if self.seconds > 0 else float("inf")


# The measured command is started by a small launcher process, not by this one: a child's
# ru_maxrss also counts the memory of the process it was forked from (Linux keeps the
# high-water mark across exec), and this process grows as it synthesises recordings.
LAUNCHER = """
import json, os, resource, sys, time
limit, out, cmd = int(sys.argv[1]), sys.argv[2], sys.argv[3:]
if limit:
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
start = time.perf_counter()
pid = os.fork()
if pid == 0:
    try:
        os.execvp(cmd[0], cmd)
    finally:
        os._exit(127)
_, status, usage = os.wait4(pid, 0)
seconds = time.perf_counter() - start
with open(out, "w") as f:
    json.dump({"seconds": seconds, "status": os.waitstatus_to_exitcode(status),
               "maxrss_kb": usage.ru_maxrss}, f)
"""


def measure(task: str, duration_s: float, samples: int, cmd: list[str],
            limit_bytes: int | None = None, env: dict[str, str] | None = None) -> Run:
    """Run cmd as a child (of a small launcher); its wall time and peak RSS (its own
    rusage, by os.wait4); limit_bytes: a cap on its address space."""
    with tempfile.TemporaryFile() as err, tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run.json"
        launcher = [sys.executable, "-S", "-c", LAUNCHER, str(limit_bytes or 0), str(out), *cmd]
        subprocess.run(launcher, stdout=subprocess.DEVNULL, stderr=err,
                       env={**os.environ, **(env or {})}, check=False)
        result = json.loads(out.read_text())
        err.seek(0)
        tail = err.read().decode(errors="replace").strip().splitlines()
    status = result["status"]
    note = ""
    if status:
        note = tail[-1][:100] if tail else f"exit {status}"
    return Run(task, duration_s, samples, result["seconds"], result["maxrss_kb"] * 1024,
               status, note)


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "yawkit.host.cli", *args]


# --------------------------------------------------------------------------- evaluate
def _self_peak() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def evaluate_child(out_json: str, argv: list[str]) -> int:
    """`yawkit evaluate` (argv) in this process, timing inside it: the imports, reading the
    log, and each method's run and score; written to out_json."""
    t0 = time.perf_counter()
    from yawkit.host import logio
    from yawkit.host.cli import main as cli_main
    from yawkit.host.compare import evaluate, methods

    times: dict[str, dict[str, float]] = {}
    phases = {"import_s": time.perf_counter() - t0}
    real_read, real_run, real_score = logio.read, methods.run, evaluate.score
    current: list[str] = []

    def read(*a, **k):
        s = time.perf_counter()
        try:
            return real_read(*a, **k)
        finally:
            phases["read_s"] = time.perf_counter() - s
            phases["read_peak_bytes"] = _self_peak()

    def run(name, *a, **k):
        s = time.perf_counter()
        try:
            return real_run(name, *a, **k)
        finally:
            times.setdefault(name, {})["run_s"] = time.perf_counter() - s
            current[:] = [name]

    def score(*a, **k):
        s = time.perf_counter()
        try:
            return real_score(*a, **k)
        finally:
            if current:
                times[current[0]]["score_s"] = time.perf_counter() - s

    logio.read, methods.run, evaluate.score = read, run, score
    try:
        status = cli_main.main(argv)
    finally:
        logio.read, methods.run, evaluate.score = real_read, real_run, real_score
    phases["total_s"] = time.perf_counter() - t0
    phases["peak_bytes"] = _self_peak()
    Path(out_json).write_text(json.dumps({"phases": phases, "methods": times}))
    return status


# --------------------------------------------------------------------------- recording
SAMPLE_DTYPE = np.dtype([("seq", "<u4"), ("kit_flags", "u1"), ("gyro_z", "<i2"),
                         ("temp", "<i2"), ("d_left", "<i2"), ("d_right", "<i2"),
                         ("yaw_bam", "<u4"), ("bias_q", "<i4"), ("manoeuvre", "u1"),
                         ("filter_flags", "u1")])
# a method with the heading's sigma appends it (docs/formats.md)
SAMPLE_SD_DTYPE = np.dtype(SAMPLE_DTYPE.descr + [("yaw_sd_q16", "<u4")])


def _crc16(body: np.ndarray) -> np.ndarray:
    """CRC-16/CCITT-FALSE of each row of a (frames, bytes) uint8 array."""
    from yawkit.host.kit import frames as fr

    table = np.asarray(fr._CRC_TABLE, dtype=np.uint32)
    crc = np.full(body.shape[0], 0xFFFF, dtype=np.uint32)
    for j in range(body.shape[1]):
        crc = ((crc << 8) & 0xFFFF) ^ table[(crc >> 8) ^ body[:, j]]
    return crc.astype(np.uint16)


def encode_samples(fields: dict[str, np.ndarray]) -> bytes:
    """Sample frames (host/kit/frames.py's format) of whole arrays, as bytes."""
    from yawkit.host.kit import frames as fr

    n = len(fields["seq"])
    dtype = SAMPLE_SD_DTYPE if "yaw_sd_q16" in fields else SAMPLE_DTYPE
    payload = np.zeros(n, dtype=dtype)
    for name in dtype.names or ():
        payload[name] = fields[name]
    size = dtype.itemsize
    body = np.empty((n, 2 + size), dtype=np.uint8)
    body[:, 0] = size
    body[:, 1] = fr.TYPE_SAMPLE
    body[:, 2:] = payload.view(np.uint8).reshape(n, size)
    frames = np.empty((n, 2 + body.shape[1] + 2), dtype=np.uint8)
    frames[:, 0], frames[:, 1] = fr.SYNC[0], fr.SYNC[1]
    frames[:, 2:-2] = body
    crc = _crc16(body)
    frames[:, -2] = crc & 0xFF
    frames[:, -1] = crc >> 8
    return frames.tobytes()


def synthesise_recording(log_path: Path, profile_path: Path, out: Path) -> int:
    """The raw UART bytes the kit would send for the log: its samples through the fixed
    model (the generated C), one sample frame per tick; returns the frame count."""
    from yawkit.codegen.native import build_native
    from yawkit.host import logio
    from yawkit.host.kit import frames as fr
    from yawkit.host.spec import profile as profile_mod

    prof = profile_mod.load(profile_path)
    log = logio.read(log_path)
    n = len(log)
    d_left, d_right = log.increments()
    temp = log.temp if log.temp is not None else np.zeros(n, dtype=np.int64)
    if prof.filter.method == "gyro-odometry":      # its own core, outputs with the sigma
        from yawkit.codegen.native import build_odo
        outs = build_odo(prof).run_arrays(log.gyro_z, d_left, d_right, temp)
        outputs = {name: outs[name] for name in ("yaw_bam", "bias_q", "manoeuvre",
                                                 "yaw_sd_q16")}
        outputs["filter_flags"] = outs["flags"]
    else:
        trace = build_native(prof).run_arrays(log.gyro_z, d_left, d_right, temp)
        outputs = {"yaw_bam": trace.yaw_bam, "bias_q": trace.bias_q,
                   "manoeuvre": trace.manoeuvre, "filter_flags": trace.flags}
    # The first frame after a reset probes the sensor (no sample, zeros); then one stepped
    # frame per log sample.
    zero = np.zeros(1, dtype=np.int64)
    fields = {"seq": np.arange(n + 1),
              "kit_flags": np.concatenate([[fr.KIT_BOOT | fr.KIT_NO_SAMPLE
                                            | fr.KIT_SENSOR_MISSING], np.zeros(n, np.int64)])}
    for name, values in (("gyro_z", log.gyro_z), ("temp", temp), ("d_left", d_left),
                         ("d_right", d_right), *outputs.items()):
        fields[name] = np.concatenate([zero, np.asarray(values, dtype=np.int64)])
    n += 1
    data = encode_samples(fields)
    # The frame encoder's bytes, on the first frames and a sample of the rest.
    size = fr.sample_frame_bytes(prof.filter.method)
    names = (SAMPLE_SD_DTYPE if "yaw_sd_q16" in fields else SAMPLE_DTYPE).names or ()
    rng = np.random.default_rng(0)
    for i in sorted(set(range(min(n, 200))) | set(rng.integers(0, n, 200).tolist())):
        frame = fr.SampleFrame(**{name: int(fields[name][i]) for name in names})
        expected = fr.encode_frame(fr.TYPE_SAMPLE, frame.payload())
        if data[i * size:(i + 1) * size] != expected:
            raise AssertionError(f"frame {i}: the vectorised encoder differs from frames.py")
    out.write_bytes(data)
    return n


# --------------------------------------------------------------------------- the runs
def run_all(durations: list[float], scenario: str, seed: int, work: Path,
            report_limit: int | None, tasks: tuple[str, ...] = TASKS,
            log=print) -> tuple[list[Run], dict[float, dict]]:
    from yawkit.host.compare import methods

    runs: list[Run] = []
    inside: dict[float, dict] = {}
    every = ",".join(methods.METHODS)
    for duration in durations:
        tag = f"{duration:g}s"
        csv = work / f"{scenario}_{tag}.csv"
        kit = csv.with_suffix(".kit.toml")
        samples = max(1, int(round(duration * 50)))
        r = measure("simulate", duration, samples,
                    cli("simulate", scenario, "--duration", f"{duration:g}", "--seed",
                        str(seed), "-o", str(csv)))
        runs.append(r)
        log(f"  simulate {tag}: {r.seconds:.1f} s, {r.peak_bytes / MB:.0f} MB")
        if not r.ok:
            continue
        samples = _samples(csv)
        r.samples = samples
        if "evaluate" in tasks:
            out_json = work / f"evaluate_{tag}.json"
            r = measure("evaluate", duration, samples,
                        [sys.executable, str(HERE), "--child-evaluate", str(out_json), "--",
                         "evaluate", str(csv), "--methods", every, "--json"])
            runs.append(r)
            if r.ok:
                inside[duration] = json.loads(out_json.read_text())
            log(f"  evaluate {tag}: {r.seconds:.1f} s, {r.peak_bytes / MB:.0f} MB")
        if "report" in tasks:
            r = measure("report", duration, samples,
                        cli("report", str(csv), "-o", str(work / f"report_{tag}")),
                        limit_bytes=report_limit)
            if not r.ok and report_limit and ("MemoryError" in r.note
                                              or "allocate" in r.note):
                r.note = f"out of memory at the {report_limit / GB:g} GB cap"
            runs.append(r)
            log(f"  report {tag}: {r.seconds:.1f} s, {r.peak_bytes / MB:.0f} MB"
                + (f" ({r.note})" if r.note else ""))
        if "verify" in tasks:
            rec = work / f"recording_{tag}.bin"
            synthesise_recording(csv, kit, rec)
            r = measure("verify", duration, samples,
                        cli("verify", str(rec), "--profile", str(kit)))
            if r.status == 1:
                r.note = "not bit-identical"
            runs.append(r)
            log(f"  verify {tag}: {r.seconds:.1f} s, {r.peak_bytes / MB:.0f} MB"
                + (f" ({r.note})" if r.note else ""))
            rec.unlink()
        for path in (csv,):
            path.unlink(missing_ok=True)
    return runs, inside


def _samples(csv: Path) -> int:
    with csv.open("rb") as f:
        return sum(chunk.count(b"\n") for chunk in iter(lambda: f.read(1 << 20), b"")) - 1


def duration_label(seconds: float) -> str:
    if seconds >= 3600 and seconds % 3600 == 0:
        return f"{seconds / 3600:g} h"
    return f"{seconds:g} s"


def rate(x: float) -> str:
    if x >= 1e6:
        return f"{x / 1e6:.2f} M"
    if x >= 1e3:
        return f"{x / 1e3:.0f} k"
    return f"{x:.0f}"


def table(runs: list[Run]) -> str:
    base = {r.task: r for r in runs if r.duration_s == min(x.duration_s for x in runs)}
    head = ("task", "log", "samples", "time [s]", "x first", "peak [MB]", "x first",
            "samples/s", "")
    rows = []
    for r in runs:
        b = base.get(r.task)
        rows.append((r.task, duration_label(r.duration_s), str(r.samples), f"{r.seconds:.2f}",
                     f"{r.seconds / b.seconds:.1f}" if b else "-",
                     f"{r.peak_bytes / MB:.0f}",
                     f"{r.peak_bytes / b.peak_bytes:.2f}" if b else "-",
                     rate(r.samples_per_s), r.note))
    widths = [max(len(x[i]) for x in (head, *rows)) for i in range(len(head))]
    fmt = lambda row: "  ".join(c.ljust(w) if i in (0, 1, 8) else c.rjust(w)  # noqa: E731
                                for i, (c, w) in enumerate(zip(row, widths))).rstrip()
    return "\n".join([fmt(head), fmt(tuple("-" * w for w in widths))] + [fmt(r) for r in rows])


def inside_table(samples: int, inside: dict) -> str:
    """Per method inside evaluate: run + score time and samples per second."""
    lines = ["method            run [s]  score [s]  samples/s"]
    total = 0.0
    for name, t in inside["methods"].items():
        s = t.get("run_s", 0.0) + t.get("score_s", 0.0)
        total += s
        lines.append(f"{name:16s}  {t.get('run_s', 0.0):7.3f}  {t.get('score_s', 0.0):9.3f}"
                     f"  {rate(samples / s) if s else '-':>9s}")
    ph = inside["phases"]
    lines.append(f"(in the process: imports {ph.get('import_s', 0):.2f} s, reading the log "
                 f"{ph.get('read_s', 0):.2f} s, the methods {total:.2f} s, all "
                 f"{ph.get('total_s', 0):.2f} s; peak memory {ph.get('peak_bytes', 0) / MB:.0f}"
                 f" MB, of which {ph.get('read_peak_bytes', 0) / MB:.0f} MB was reached while "
                 "reading the log)")
    return "\n".join(lines)


@dataclass
class Target:
    name: str
    met: bool
    text: str


def targets(runs: list[Run], inside: dict[float, dict]) -> list[Target]:
    """Issue 12's targets, judged on the longest log measured (the 24 h one in a full run)."""
    longest = max(r.duration_s for r in runs)
    at = {r.task: r for r in runs if r.duration_s == longest}
    out = []
    for task in ("simulate", "evaluate", "report", "verify"):
        r = at.get(task)
        if r is None:
            continue
        met = r.ok and r.peak_bytes <= PEAK_LIMIT_BYTES
        out.append(Target(f"{task} peak memory", met,
                          f"{task} of the {duration_label(longest)} log: peak "
                          f"{r.peak_bytes / MB:.0f} MB, target <= {PEAK_LIMIT_BYTES / MB:.0f} MB"
                          + ("" if r.ok else f" (failed: {r.note})")))
    r = at.get("evaluate")
    if r is not None:
        want = EVALUATE_SPEEDUP * TODAY_EVALUATE_SPS
        out.append(Target("evaluate speed", r.ok and r.samples_per_s >= want,
                          f"evaluate, all methods, {duration_label(longest)}: "
                          f"{rate(r.samples_per_s)} samples/s, target >= {rate(want)} "
                          f"({EVALUATE_SPEEDUP:g} x today's {rate(TODAY_EVALUATE_SPS)})"))
        times = inside.get(longest, {}).get("methods", {})
        for name in OWN_METHODS:
            t = times.get(name)
            if t is None:
                continue
            s = t.get("run_s", 0.0) + t.get("score_s", 0.0)
            sps = r.samples / s if s else float("inf")
            out.append(Target(f"{name} speed", sps >= OWN_METHOD_SPS,
                              f"{name} inside evaluate: {rate(sps)} samples/s, target >= "
                              f"{rate(OWN_METHOD_SPS)}"))
    return out


def peers_note(samples: int, runs: list[Run], inside: dict[float, dict]) -> str:
    """How much of evaluate the peers that call a library per sample take (Fusion)."""
    longest = max(inside) if inside else None
    if longest is None:
        return ""
    ev = next(r for r in runs if r.task == "evaluate" and r.duration_s == longest)
    t = inside[longest]["methods"].get("fusion")
    if not t:
        return ""
    s = t.get("run_s", 0.0) + t.get("score_s", 0.0)
    rest = ev.seconds - s
    return (f"fusion (imufusion, one library call per sample) takes {s:.2f} s of evaluate's "
            f"{ev.seconds:.2f} s ({100 * s / ev.seconds:.0f} %, {rate(samples / s)} samples/s); "
            f"without it evaluate would run at {rate(samples / rest)} samples/s")


def _tasks(p: argparse.ArgumentParser, text: str) -> tuple[str, ...]:
    """--tasks: simulate and the tasks named, in TASKS' order."""
    named = {t.strip() for t in text.split(",") if t.strip()}
    unknown = sorted(named - set(TASKS))
    if unknown:
        p.error(f"--tasks: unknown {', '.join(unknown)}; known: {', '.join(TASKS[1:])}")
    return tuple(t for t in TASKS if t == "simulate" or t in named)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child-evaluate"]:
        return evaluate_child(argv[1], argv[3:])
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="a smoke run on 20 s and 60 s logs")
    p.add_argument("--durations", help="comma-separated log durations [s] (default "
                   "300,3600,21600,86400; --quick: 20,60)")
    p.add_argument("--scenario", default="bounce")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--report-limit-gb", type=float, default=8.0,
                   help="address-space cap of the report run (0: none)")
    p.add_argument("--work", help="folder for the logs (default: a temporary one)")
    p.add_argument("--tasks", help="comma-separated tasks to measure besides simulate, of "
                   + ", ".join(TASKS[1:]) + " (default: all)")
    args = p.parse_args(argv)
    tasks = TASKS if not args.tasks else _tasks(p, args.tasks)
    if args.durations:
        durations = [float(x) for x in args.durations.split(",") if x.strip()]
    else:
        durations = list(QUICK_DURATIONS if args.quick else DURATIONS)
    limit = int(args.report_limit_gb * GB) if args.report_limit_gb > 0 else None
    with tempfile.TemporaryDirectory(prefix="host_scale_") as tmp:
        work = Path(args.work) if args.work else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        print(f"host_scale: {args.scenario}, seed {args.seed}, logs of "
              + ", ".join(duration_label(d) for d in durations)
              + (" (quick: a smoke run, not the targets' 24 h)" if args.quick else "")
              + ("" if tasks == TASKS else f"; tasks {', '.join(tasks)}"), flush=True)
        runs, inside = run_all(durations, args.scenario, args.seed, work, limit, tasks,
                               log=lambda text: print(text, flush=True))
    print()
    print(table(runs))
    longest = max(durations)
    if longest in inside:
        samples = next(r.samples for r in runs if r.task == "evaluate"
                       and r.duration_s == longest)
        print()
        print(f"inside evaluate, {duration_label(longest)} log ({samples} samples):")
        print(inside_table(samples, inside[longest]))
        note = peers_note(samples, runs, inside)
        if note:
            print(note)
    found = targets(runs, inside)
    print()
    print(f"targets (issue 12, for a 24 h log; judged on the {duration_label(longest)} one"
          + (": not the targets' log, a smoke run" if longest != DAY_S else "") + "):")
    for t in found:
        print(f"  [{'met' if t.met else 'MISSED'}] {t.text}")
    missed = [t.name for t in found if not t.met]
    failed = [f"{r.task} {duration_label(r.duration_s)}" for r in runs if not r.ok]
    if failed:
        print("failed: " + ", ".join(failed))
    if missed:
        print("missed: " + ", ".join(missed))
    return 1 if missed or failed else 0


if __name__ == "__main__":
    sys.exit(main())

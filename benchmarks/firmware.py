"""Firmware benchmark: image size, RAM with the stack, loop time and simulation speed.

For a kit profile (default: the packaged one) it builds the firmware, reads avr-size, and
runs it in the virtual kit (simavr) on a simulated `cleaning` log, once plain and once with
the commands (a ping: the longest tick, which encodes the 62-byte reply; reset-yaw and
recalibrate forced, as the robot drives; a reset-yaw not forced, which the kit refuses).
Printed, with the project's targets:

- flash (.text + .data) and static RAM (.data + .bss + .noinit), from avr-size;
- RAM including the stack: static + the deepest stack the harness saw (it paints the
  free RAM and looks for the lowest byte written, interrupts included);
- busy cycles per tick (PB0 high, from the tick's wake-up to the end of its work), worst
  and mean, and as a share of the period (320 000 cycles at 16 MHz and 50 Hz);
- simulated speed vs real time for the log (median of --repeat runs), as the harness
  measures it (its run loop) and for the whole run() call (process start and files too).

simavr 1.6 does not model the TWI bit rate (docs/virtual_kit.md): the per-tick burst read
takes ~100 us there against ~260 us on silicon at 400 kHz.  The estimate for silicon adds
the difference; the target is checked on the measured figure, as the tests do.

    python benchmarks/firmware.py [--profile host/profiles/kit.toml] [--duration 60] [--seed 1]
        [--repeat 3] [--json out.json]

Exit status 0 when every target is met, 1 otherwise.
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

from yawkit.codegen import build as fb
from yawkit.codegen import virtual_kit as vk
from yawkit.codegen.loop_budget import encoder_isr_cycles
from yawkit.host.kit import frames
from yawkit.host.sim.simulate import simulate
from yawkit.host.spec import profile as profile_mod

# Issue 17's targets (headroom for the user's own work): the image within 16 KB of flash
# and 1 KB of RAM with its stack, the worst tick within 10 % of the period on silicon with
# both encoders at the profile's top speed (the measured worst, plus the TWI time simavr
# does not charge, plus every encoder interrupt of a tick at [encoders] max_wheel_rpm).
TARGETS = {"flash_bytes": 16 * 1024, "ram_with_stack_bytes": 1024,
           "tick_share_worst": 0.10, "speed_ratio": 20.0}
SIMAVR_TWI_BYTE_US = 10.0       # simavr 1.6: ~10 us a TWI byte whatever TWBR says
BURST_BYTES = 11                # SLA+W, register, SLA+R, 8 data bytes
BURST_BITS = BURST_BYTES * 9 + 3   # 9 bit times a byte, START, repeated START, STOP


def twi_correction_cycles(profile) -> int:
    """Cycles a tick's burst read takes on silicon beyond what simavr 1.6 charges."""
    f = profile.kit.f_cpu_hz
    silicon = BURST_BITS / profile.gyro.i2c_hz * f
    simavr = BURST_BYTES * SIMAVR_TWI_BYTE_US * 1e-6 * f
    return max(0, round(silicon - simavr))


def top_speed_profile(profile):
    """The profile with max_ticks_per_sample at the counts a tick holds at [encoders]
    max_wheel_rpm (the robot's top speed; max_ticks_per_sample when the key is 0)."""
    e, k = profile.encoders, profile.kit
    if e.max_wheel_rpm <= 0:
        return profile
    counts = math.ceil(e.max_wheel_rpm / 60.0 * e.ticks_per_rev / k.sample_hz)
    return profile.replace(encoders={"max_ticks_per_sample": min(counts, e.max_ticks_per_sample)})


def measure(profile, duration_s: float, seed: int, repeat: int, work: Path) -> dict:
    built = fb.build_firmware(profile, work / "firmware")
    harness = vk.build_harness(work / "virtual_kit")
    log = simulate("cleaning", profile, duration_s=duration_s, seed=seed)
    period = round(profile.kit.f_cpu_hz / profile.kit.sample_hz)

    plain_runs, call_ratios = [], []
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        r = vk.run(built.elf, log, profile=profile, harness=harness)
        wall = time.perf_counter() - t0
        plain_runs.append(r)
        call_ratios.append(r.sim_seconds / wall)
    plain = plain_runs[-1]
    # the robot drives: reset-yaw and recalibrate forced (they act), and one reset-yaw
    # unforced (refused: the reply path)
    rx = [(3.005, frames.encode_command(frames.CMD_PING)),
          (duration_s / 2 + 0.005, frames.encode_command(frames.CMD_RESET_YAW, force=True)),
          (duration_s * 0.6 + 0.005, frames.encode_command(frames.CMD_RESET_YAW)),
          (duration_s * 0.75 + 0.005, frames.encode_command(frames.CMD_RECALIBRATE,
                                                             force=True))]
    cmds = vk.run(built.elf, log, profile=profile, harness=harness, rx=rx)
    for r in (*plain_runs, cmds):
        if r.crashed or r.stop_reason != "log_done" or r.warnings:
            raise SystemExit(f"virtual kit run went wrong: {r.summary()}; {r.warnings}")
    size = built.size
    ram = cmds.measurements["ram"]
    stack = max(r.stack_max_bytes for r in (plain, cmds))
    worst = max(plain.busy_cycles_max, cmds.busy_cycles_max)
    return {
        "profile": str(profile.source), "log": f"cleaning, {duration_s:g} s, seed {seed}",
        "f_cpu_hz": profile.kit.f_cpu_hz, "sample_hz": profile.kit.sample_hz,
        "period_cycles": period,
        "flash_bytes": size.flash, "text_bytes": size.text, "data_bytes": size.data,
        "bss_bytes": size.bss, "noinit_bytes": size.noinit, "static_ram_bytes": size.ram,
        "harness_static_ram_bytes": ram["static_bytes"], "stack_max_bytes": stack,
        "stack_max_bytes_plain": plain.stack_max_bytes,
        "ram_with_stack_bytes": ram["static_bytes"] + stack,
        "busy_cycles_worst": worst, "busy_cycles_worst_plain": plain.busy_cycles_max,
        "busy_cycles_mean": plain.busy_cycles_mean,
        "busy_cycles_min": plain.measurements["busy_cycles_min"],
        "twi_correction_cycles": twi_correction_cycles(profile),
        "encoder_isr_top_cycles": encoder_isr_cycles(top_speed_profile(profile)),
        "top_counts_per_tick": top_speed_profile(profile).encoders.max_ticks_per_sample,
        "overruns": plain.measurements["overruns"] + cmds.measurements["overruns"],
        "ticks": plain.tick_count,
        "speed_ratio": statistics.median(r.speed_ratio for r in plain_runs),
        "speed_ratio_call": statistics.median(call_ratios),
        "speed_ratios": [round(r.speed_ratio, 1) for r in plain_runs],
        "sim_seconds": plain.sim_seconds,
    }


def report(m: dict) -> tuple[str, bool]:
    p = m["period_cycles"]
    tw = m["twi_correction_cycles"]
    top = m["busy_cycles_worst"] + tw + m["encoder_isr_top_cycles"]

    def pct(c: float) -> str:
        return f"{100 * c / p:.2f} % of {p:,}"

    rows = [
        ("flash (.text + .data)", f"{m['flash_bytes']} B (.text {m['text_bytes']} + .data "
         f"{m['data_bytes']})", m["flash_bytes"] <= TARGETS["flash_bytes"],
         f"<= {TARGETS['flash_bytes']} B"),
        ("static RAM (avr-size)", f"{m['static_ram_bytes']} B (.data {m['data_bytes']} + .bss "
         f"{m['bss_bytes']} + .noinit {m['noinit_bytes']})", None, ""),
        ("RAM incl. stack (simavr)", f"{m['ram_with_stack_bytes']} B (static "
         f"{m['harness_static_ram_bytes']} + max stack {m['stack_max_bytes']}; plain run "
         f"stack {m['stack_max_bytes_plain']})",
         m["ram_with_stack_bytes"] <= TARGETS["ram_with_stack_bytes"],
         f"<= {TARGETS['ram_with_stack_bytes']} B"),
        ("busy cycles, worst", f"{m['busy_cycles_worst']:,} ({pct(m['busy_cycles_worst'])}; "
         f"the ping tick; plain run {m['busy_cycles_worst_plain']:,})",
         None, ""),
        ("busy cycles, mean", f"{m['busy_cycles_mean']:,.0f} ({pct(m['busy_cycles_mean'])}; "
         f"min {m['busy_cycles_min']:,})", None, ""),
        ("  on silicon (estimate)", f"worst ~{m['busy_cycles_worst'] + tw:,}, mean "
         f"~{m['busy_cycles_mean'] + tw:,.0f} (+{tw:,} cycles of TWI transfer simavr does "
         "not charge)", None, ""),
        ("  worst, encoders at top", f"~{top:,} ({pct(top)}: + {m['encoder_isr_top_cycles']:,} "
         f"cycles of encoder interrupts with both wheels at top speed, "
         f"{m['top_counts_per_tick']} counts a tick)",
         top <= TARGETS["tick_share_worst"] * p,
         f"<= {100 * TARGETS['tick_share_worst']:.0f} % of the period"),
        ("speed vs real time", f"{m['speed_ratio']:.0f}x (harness loop; whole run() call "
         f"{m['speed_ratio_call']:.0f}x; runs {m['speed_ratios']})",
         m["speed_ratio_call"] >= TARGETS["speed_ratio"], ">= 20x"),
    ]
    ok = all(r[2] is not False for r in rows) and m["overruns"] == 0
    width = max(len(r[0]) for r in rows)
    lines = [f"firmware benchmark: profile {m['profile']}, {m['f_cpu_hz'] / 1e6:g} MHz, "
             f"{m['sample_hz']} Hz; virtual kit on {m['log']} ({m['ticks']} ticks)"]
    for name, value, passed, target in rows:
        verdict = "" if passed is None else f"  [{'PASS' if passed else 'FAIL'} {target}]"
        lines.append(f"  {name:<{width}}  {value}{verdict}")
    lines.append(f"  overruns: {m['overruns']}")
    lines.append("all targets met" if ok else "TARGETS MISSED")
    return "\n".join(lines), ok


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", metavar="KIT.TOML")
    parser.add_argument("--duration", type=float, default=60.0, metavar="S")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--repeat", type=int, default=3, help="plain runs for the speed")
    parser.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    args = parser.parse_args(argv)
    prof = profile_mod.load(args.profile)
    with tempfile.TemporaryDirectory(prefix="yawkit-bench-") as tmp:
        m = measure(prof, args.duration, args.seed, args.repeat, Path(tmp))
    text, ok = report(m)
    print(text)
    if args.json:
        Path(args.json).write_text(json.dumps({**m, "targets": TARGETS, "ok": ok}, indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""gyro-odometry's core on the ATmega328P: the worst tick's cycles in simavr (avr-gcc -Os,
every AVR output checked against the fixed model on the way), the worst by stage, and the
core's flash and RAM, against the issue's targets (issue 17: the loop's worst tick within
10 % of the period with the FIFO read and both encoders, the image within 16 KB of flash
and 1 KB of RAM with its stack). Prints the figures; exits 1 on a miss.

    python benchmarks/odo_avr.py [--time]      # --time: the time regressor's core

The loop's worst tick: the firmware's own work in it (codegen/loop_budget.py's budget
without its filter step: the MPU-6050 reads the CPU waits for, the rest of the tick, the
interrupts with both wheels at top speed) plus this core's worst step. The image: the
firmware without its filter core (FIRMWARE_REST_FLASH, FIRMWARE_REST_RAM: README's zaru
image less the zaru core) plus this core as linked, its state and its deepest stack.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from yawkit.codegen.bench.odo import run_odo_bench  # noqa: E402
from yawkit.codegen.core_size import odo_core_size  # noqa: E402
from yawkit.codegen.loop_budget import loop_budget  # noqa: E402
from yawkit.host.spec import profile as profile_mod  # noqa: E402

TICK_SHARE = 0.10
# The firmware without a filter core: README's zaru image (benchmarks/firmware.py: 13,276 B
# of flash, 628 B of RAM with its stack) less the zaru core as codegen/core_size.py reports
# it (5,984 B of flash, a 96-byte state).
FIRMWARE_REST_FLASH = 13_276 - 5_984    # the zaru image less its core [B]
FIRMWARE_REST_RAM = 628 - 96            # ... its RAM with stack less the zaru state [B]
FLASH_MAX = 16 * 1024
RAM_MAX = 1024


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--time", action="store_true", help="the time regressor's core")
    args = ap.parse_args(argv)
    prof = profile_mod.default()
    has_temp = not args.time
    r = run_odo_bench(prof, has_temp)
    size = odo_core_size(prof, has_temp)
    period = prof.kit.f_cpu_hz / prof.kit.sample_hz
    b = loop_budget(prof)
    firmware = round(b.twi_s * prof.kit.f_cpu_hz) + b.rest_cycles + b.isr_cycles
    tick = firmware + r.cycles_worst
    print(f"gyro-odometry core ({'temperature' if has_temp else 'time'} regressor), "
          f"{len(r.cycles)} steps in simavr, every output = the fixed model's")
    print(f"  cycles per step: worst {r.cycles_worst} (step {r.worst_step}, stage "
          f"{r.stages[r.worst_step]}), mean {r.cycles_mean:.0f}")
    print("  worst by stage: " + ", ".join(f"{k}: {v}" for k, v in r.stage_cycles().items())
          + "  (0: no stage; 10 k + 1: stage k left over, then a block's end)")
    print(f"  the loop's worst tick: the firmware's own {firmware} cycles (reads "
          f"{b.twi_s * 1e3:.3f} ms, rest {b.rest_cycles}, interrupts at top speed "
          f"{b.isr_cycles}) + this core's worst {r.cycles_worst} = {tick} cycles, "
          f"{100 * tick / period:.1f} % of the {period:.0f}-cycle period (target "
          f"{100 * TICK_SHARE:.0f} %; the firmware alone takes {100 * firmware / period:.1f} %)")
    print(f"  core: {size.describe()}; as linked with its libgcc routines "
          f"{r.core_flash_bytes} B; deepest stack of the bench {r.stack_max_bytes} B")
    flash = FIRMWARE_REST_FLASH + r.core_flash_bytes
    ram = FIRMWARE_REST_RAM + size.state_bytes + size.static_ram_bytes \
        + (r.stack_max_bytes or 0)
    print(f"  image estimate: flash {flash} B (target {FLASH_MAX}), RAM {ram} B with the "
          f"core's state and stack (target {RAM_MAX})")
    misses = [name for name, ok in (("tick", tick <= TICK_SHARE * period),
                                    ("flash", flash <= FLASH_MAX), ("ram", ram <= RAM_MAX))
              if not ok]
    print("targets: " + ("all met" if not misses else "missed: " + ", ".join(misses)))
    return 1 if misses else 0


if __name__ == "__main__":
    sys.exit(main())

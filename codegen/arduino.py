"""`codegen arduino`: the filter core as an Arduino library for a profile (docs/arduino.md).

The library folder holds library.properties, src/ (the generated core, YawKitConfig.h with
the profile's sensor and pin numbers, the YawKit class and its sensor helpers, the
telemetry frames: the kit firmware's own frame.c and crc16.c) and two examples: Yaw (the
heading on the serial monitor) and Telemetry (the kit's frames, for yawkit record, monitor
and verify). Every number is computed here; the templates (templates/arduino_*.j2) place
them."""
from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from yawkit.host import __version__
from yawkit.host.kit.frames import method_has_sd
from yawkit.host.kit.motion import STILL_S, still_ticks
from yawkit.host.spec.profile import Profile

from .firmware import BUSY_PIN, mpu_registers, mpu_start_s, profile_id
from .generate import render, write_filter_sources
from .paths import firmware_source_dir

LIBRARY = "YawKit"
# file in the library <- its template (codegen/templates/arduino_<name>.j2)
TEMPLATES = {
    "library.properties": "arduino_library.properties",
    "src/YawKitConfig.h": "arduino_YawKitConfig.h",
    "src/YawKit.h": "arduino_YawKit.h",
    "src/YawKit.cpp": "arduino_YawKit.cpp",
    "src/YawKitTelemetry.h": "arduino_YawKitTelemetry.h",
    "src/YawKitTelemetry.cpp": "arduino_YawKitTelemetry.cpp",
    "examples/Yaw/Yaw.ino": "arduino_Yaw.ino",
    "examples/Telemetry/Telemetry.ino": "arduino_Telemetry.ino",
}
FIRMWARE_FILES = ("frame.h", "frame.c", "crc16.h", "crc16.c")   # portable C, copied as is
EXAMPLES = ("Yaw", "Telemetry")
MODES = ("x2", "single")    # what attachInterrupt can count: an interrupt on A only


class ArduinoError(ValueError):
    """A profile the Arduino library cannot serve (the message says what to change)."""


def uno_pin(name: str) -> int:
    """The Uno's Arduino pin number of an ATmega328P pin name (PD2 -> 2, PB0 -> 8,
    PC0 -> 14 = A0)."""
    port, bit = name[1], int(name[2])
    return {"D": 0, "B": 8, "C": 14}[port] + bit


def arduino_context(profile: Profile, method: str | None = None) -> dict[str, Any]:
    """What the Arduino templates place, from the profile."""
    e, g, k = profile.encoders, profile.gyro, profile.kit
    if e.mode not in MODES:
        raise ArduinoError(
            f"{profile.source}: encoders.mode = {e.mode!r}: the Arduino library counts "
            f"with attachInterrupt on channel A only ({' or '.join(MODES)}); x4 needs "
            "interrupts on B too (the kit's firmware has them): use mode = \"x2\" with "
            "ticks_per_rev halved")
    if 1_000_000 % k.sample_hz:
        raise ArduinoError(f"{profile.source}: kit.sample_hz = {k.sample_hz}: the sketch's "
                           "period is whole microseconds; choose a rate that divides 1e6")
    keys = ("left_a", "left_b", "right_a", "right_b")
    names = {key: getattr(e, key) for key in keys}
    for key, name in names.items():
        if name == BUSY_PIN:
            raise ArduinoError(f"{profile.source}: encoders.{key} = {name!r}: that is pin "
                               f"{uno_pin(name)}, the examples' busy pin (the kit firmware's "
                               "too); choose another pin")
    return {
        "library": LIBRARY,
        "version": __version__,
        "source": profile.source,
        "profile_id": profile_id(profile),
        "method": method or profile.filter.method,
        "has_sd": method_has_sd(method or profile.filter.method),
        "sample_hz": k.sample_hz,
        "period_us": 1_000_000 // k.sample_hz,
        "baud": k.baud,
        "i2c_hz": g.i2c_hz,
        "mpu": mpu_registers(profile),
        "mpu_addr": f"0x{g.address:02X}",
        "full_scale_dps": g.full_scale_dps,
        "dlpf_hz": g.dlpf_hz,
        "mpu_start_ms": round(mpu_start_s(profile) * 1000),
        "enc_mode": e.mode,
        "pins": {key: uno_pin(name) for key, name in names.items()},
        "busy_pin": uno_pin(BUSY_PIN),
        "still_ticks": still_ticks(k.sample_hz),
        "still_ms": f"{STILL_S * 1000:g}",
        "pin_names": names,
    }


def write_arduino_library(profile: Profile, out_dir: str | Path, method: str | None = None
                          ) -> list[Path]:
    """Write the library into out_dir (the library's own folder, e.g.
    ~/Arduino/libraries/YawKit); returns the paths written."""
    context = arduino_context(profile, method)
    out = Path(out_dir)
    (out / "src").mkdir(parents=True, exist_ok=True)
    written = [out / "library.properties"]
    (out / "library.properties").write_text(render(TEMPLATES["library.properties"], context))
    written += write_filter_sources(profile, out / "src", method=method)
    for rel, template in TEMPLATES.items():
        if rel == "library.properties":
            continue
        path = out / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(render(template, context))
        written.append(path)
    firmware = firmware_source_dir()
    for name in FIRMWARE_FILES:
        written.append(Path(shutil.copyfile(firmware / name, out / "src" / name)))
    return written


# Debian's arduino-builder (packages arduino-builder, arduino-ctags, arduino-core-avr):
# the AVR core under /usr/share/arduino, the builder's platform.txt under
# /usr/share/arduino-builder, the tools on PATH; Debian 12's core wants DECIMAL_DIG, which
# its avr-gcc 5.4 lacks in C++.
DEBIAN_BUILDER_ARGS = ("-hardware", "/usr/share/arduino/hardware",
                       "-hardware", "/usr/share/arduino-builder", "-tools", "/usr/bin",
                       "-prefs", "compiler.cpp.extra_flags=-DDECIMAL_DIG=17")
UNO_FQBN = "arduino:avr:uno"
BUILDER_HINT = "apt-get install arduino-builder arduino-ctags arduino-core-avr"


def build_example(library_dir: str | Path, example: str, build_dir: str | Path,
                  fqbn: str = UNO_FQBN) -> tuple[Path, str]:
    """Compile one of the library's examples with Debian's arduino-builder (all warnings
    on) into build_dir; returns the ELF and the builder's output."""
    import subprocess

    builder = shutil.which("arduino-builder")
    if builder is None:
        raise ArduinoError(f"arduino-builder not found: {BUILDER_HINT}")
    if example not in EXAMPLES:
        raise ArduinoError(f"example {example!r}: one of {', '.join(EXAMPLES)}")
    library = Path(library_dir).resolve()
    sketch = library / "examples" / example / f"{example}.ino"
    out = Path(build_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    cmd = [builder, "-compile", *DEBIAN_BUILDER_ARGS, "-libraries", str(library.parent),
           "-fqbn", fqbn, "-build-path", str(out), "-warnings", "all", str(sketch)]
    run = subprocess.run(cmd, capture_output=True, text=True)
    output = run.stdout + run.stderr
    elf = out / f"{example}.ino.elf"
    if run.returncode or not elf.is_file():
        raise ArduinoError(f"{' '.join(cmd)} failed:\n{output[-4000:]}")
    return elf, output

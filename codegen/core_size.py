"""Flash and RAM of the generated filter core alone, compiled for the ATmega328P."""
from __future__ import annotations

import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from yawkit.host.spec.profile import Profile

from .build import APT_HINT, ToolMissingError
from .generate import write_filter_sources

AVR_FLAGS = ["-std=c99", "-Os", "-mmcu=atmega328p", "-fno-common", "-Wall", "-Wextra", "-Wconversion",
             "-Werror"]


@dataclass(frozen=True)
class CoreSize:
    variant: str        # "fixed" or "float"
    method: str
    flash_bytes: int    # code + constant tables (the attenuator table is in flash)
    state_bytes: int    # sizeof the state struct on the AVR
    static_ram_bytes: int  # RAM the core itself reserves (.data + .bss): none by design

    def describe(self) -> str:
        return (f"filter core ({self.variant}, {self.method}): flash {self.flash_bytes} B, "
                f"state {self.state_bytes} B (one struct, owned by the caller), "
                f"static RAM {self.static_ram_bytes} B")


def core_size(profile: Profile, method: str | None = None, variant: str = "fixed") -> CoreSize:
    """Compile the core with avr-gcc -Os; avr-size of the object gives flash and static RAM,
    and a probe object holding one state struct gives its size on the AVR."""
    gcc = shutil.which("avr-gcc")
    if gcc is None:
        raise ToolMissingError(f"avr-gcc not found: {APT_HINT}")
    method = method or profile.filter.method
    if method == "gyro-odometry" and variant == "fixed":
        return odo_core_size(profile)          # its core is odo_filter.c with xfloat.c
    stem, state_type = (("yaw_filter", "yf_state_t") if variant == "fixed"
                        else ("yaw_filter_float", "yff_state_t"))
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        write_filter_sources(profile, folder, method=method, variant=variant)
        probe = folder / "probe.c"
        probe.write_text(f'#include "{stem}.h"\n{state_type} probe_state;\n')
        for name in (stem, "probe"):
            cmd = [gcc, *AVR_FLAGS, "-c", str(folder / f"{name}.c"), "-o",
                   str(folder / f"{name}.o")]
            result = subprocess.run(cmd, capture_output=True, text=True)
            if result.returncode:
                raise RuntimeError(f"{' '.join(cmd)}\n{result.stderr}")
        core = _sections(folder / f"{stem}.o")
        state = _sections(folder / "probe.o")
    flash = sum(v for k, v in core.items() if k.startswith((".text", ".progmem", ".rodata",
                                                            ".data")))
    ram = sum(v for k, v in core.items() if k.startswith((".data", ".bss")))
    state_bytes = sum(v for k, v in state.items() if k.startswith((".bss", ".data")))
    return CoreSize(variant=variant, method=method, flash_bytes=flash,
                    state_bytes=state_bytes, static_ram_bytes=ram)


def _sections(obj: Path) -> dict[str, int]:
    """Section name -> size of an object file, from `avr-size -A`."""
    tool = shutil.which("avr-size")
    if tool is None:
        raise ToolMissingError(f"avr-size not found: {APT_HINT}")
    out = subprocess.run([tool, "-A", str(obj)], capture_output=True, text=True, check=True)
    sections = {}
    for line in out.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            sections[parts[0]] = int(parts[1])
    return sections


def odo_core_size(profile: Profile, has_temp: bool = True) -> CoreSize:
    """gyro-odometry's core (odo_filter.c with the xfloat.c it needs) compiled with avr-gcc
    -Os as core_size does: flash of both objects (library routines not counted: see
    codegen/bench/odo.py for the linked figure), the state struct's size, static RAM."""
    from .generate import write_odo_sources

    gcc = shutil.which("avr-gcc")
    if gcc is None:
        raise ToolMissingError(f"avr-gcc not found: {APT_HINT}")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        write_odo_sources(profile, folder, has_temp)
        (folder / "probe.c").write_text('#include "odo_filter.h"\nof_state_t probe_state;\n')
        sections: dict[str, dict[str, int]] = {}
        for name in ("odo_filter", "xfloat", "probe"):
            cmd = [gcc, *AVR_FLAGS, "-c", str(folder / f"{name}.c"), "-o",
                   str(folder / f"{name}.o")]
            result = subprocess.run(cmd, capture_output=True, text=True)
            if result.returncode:
                raise RuntimeError(f"{' '.join(cmd)}\n{result.stderr}")
            sections[name] = _sections(folder / f"{name}.o")
    flash = ram = 0
    for name in ("odo_filter", "xfloat"):
        core = sections[name]
        flash += sum(v for k, v in core.items() if k.startswith((".text", ".progmem",
                                                                  ".rodata", ".data")))
        ram += sum(v for k, v in core.items() if k.startswith((".data", ".bss", ".rodata")))
    state = sum(v for k, v in sections["probe"].items() if k.startswith((".bss", ".data")))
    return CoreSize(variant="fixed", method="gyro-odometry", flash_bytes=flash,
                    state_bytes=state, static_ram_bytes=ram)

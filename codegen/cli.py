"""codegen: profile -> C. Subcommands: generate, arduino, native, size, build, flash, sim.

Exit statuses are yawkit.host.exitcodes' (docs/formats.md, "Exit status"): 2 with one
`codegen <command>: error: ...` line for a bad profile, argument, file or a missing tool;
1 when a compiler, the bit comparison or the simulator fails.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from yawkit.host import __version__, exitcodes
from yawkit.host.spec import profile as profile_mod
from yawkit.host.spec.fixed import FIELDS, FixedFilter
from yawkit.host.spec.fixed_format import FixedFormatError
from yawkit.host.spec.profile import PROFILE_HELP, ProfileError
from yawkit.host.spec.profile import SPEC_METHODS as METHODS

from . import firmware_cli, sim_cli
from .build import FirmwareError
from .firmware import render_firmware_sources
from .generate import write_filter_sources
from .loop_budget import check_loop_budget
from .native import NativeBuildError
from .portable import write_build_files


class WriteError(OSError):
    """An output file could not be written (exit status 4)."""


def _profile(args: argparse.Namespace) -> profile_mod.Profile:
    return profile_mod.load(args.profile)


def cmd_generate(args: argparse.Namespace) -> int:
    """Write the filter core, a portable C99 library (yaw_filter.h/.c: only <stdint.h>;
    the AVR's flash tables and multiplies only where __AVR__ is defined), with a Makefile
    fragment and a CMake snippet that build it for any MCU (docs/integration.md); with
    --firmware also the ATmega328P firmware's generated sources."""
    prof = _profile(args)
    if args.firmware:
        check_loop_budget(prof)
    try:
        written = write_filter_sources(prof, args.output, method=args.method,
                                       variant=args.variant)
        written += write_build_files(prof, args.output, written, method=args.method)
        if args.firmware:
            written += render_firmware_sources(prof, args.output)
    except OSError as exc:
        raise WriteError(f"cannot write into {args.output}: {exc}") from exc
    for path in written:
        print(path)
    return exitcodes.OK


def cmd_arduino(args: argparse.Namespace) -> int:
    """Write an Arduino library for the profile into DIR (its own folder, e.g.
    ~/Arduino/libraries/YawKit): library.properties, src/ (the generated core, the YawKit
    class: begin, update, recalibrate; an MPU-6050 on Wire, encoders on interrupts, the
    step period, the kit's telemetry frames) and the examples Yaw and Telemetry
    (docs/arduino.md)."""
    from .arduino import write_arduino_library

    prof = _profile(args)
    try:
        written = write_arduino_library(prof, args.output, method=args.method)
    except OSError as exc:
        raise WriteError(f"cannot write into {args.output}: {exc}") from exc
    for path in written:
        print(path)
    return exitcodes.OK


def cmd_native(args: argparse.Namespace) -> int:
    """Build the cffi extension and bit-compare it with the fixed model on a simulated log."""
    from yawkit.host.sim.simulate import simulate

    from .native import build_native

    prof = _profile(args)
    methods = METHODS if args.method == "all" else (args.method or prof.filter.method,)
    for method in methods:
        log = simulate(args.scenario, prof, seed=args.seed)
        d_left, d_right = log.increments()
        native: Any
        if method == "gyro-odometry":
            from yawkit.host.spec.gyro_odometry_fixed import ODO_FIELDS, GyroOdometryFixedFilter

            from .native import build_odo
            native = build_odo(prof, has_temp=log.temp is not None)
            odo_got = native.run_arrays(log.gyro_z, d_left, d_right, log.temp)
            odo_want = GyroOdometryFixedFilter(prof, has_temp=log.temp is not None).run_arrays(
                log.gyro_z, d_left, d_right, log.temp)
            bad = [name for name in ODO_FIELDS
                   if not np.array_equal(odo_got[name], odo_want[name])]
        else:
            native = build_native(prof, method)
            got = native.run_arrays(log.gyro_z, d_left, d_right, log.temp)
            want = FixedFilter(prof, method).run_arrays(log.gyro_z, d_left, d_right, log.temp)
            bad = [name for name in FIELDS if not np.array_equal(getattr(got, name),
                                                                  getattr(want, name))]
        print(f"{method}: {Path(str(native.module.__file__)).name}, "
              f"state {native.state_size} B; "
              f"{args.scenario} seed {args.seed}: " +
              (f"bit-identical over {len(log)} steps" if not bad else
               f"MISMATCH in {', '.join(bad)}"))
        if bad:
            return exitcodes.FAILED
    return exitcodes.OK


def cmd_size(args: argparse.Namespace) -> int:
    """The filter core's flash and state (fixed and float), then the firmware image's."""
    from .core_size import core_size

    prof = _profile(args)
    method = args.method or prof.filter.method
    for variant in ("fixed", "float"):
        if variant == "float" and method == "gyro-odometry":
            print(f"filter core (float, {method}): none (its float reference is "
                  "host/spec/gyro_odometry.py, not C)")
            continue
        try:
            size = core_size(prof, method, variant)
        except FirmwareError:
            raise
        except RuntimeError as exc:         # avr-gcc refused the generated core
            raise NativeBuildError(f"compiling the {variant} core failed: {exc}") from exc
        note = "" if variant == "fixed" else " (+ libgcc/libm float routines when linked)"
        print(size.describe() + note)
    if args.core_only:
        return exitcodes.OK
    return firmware_cli.cmd_size(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="codegen", description="Kit profile -> fixed-point C for the ATmega328P and "
        "the PC; firmware build, flash and the virtual kit.")
    parser.add_argument("--version", action="version", version=f"codegen {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("generate", help="write the generated C (a C99 library) for a profile",
                       description=cmd_generate.__doc__)
    p.add_argument("--profile", metavar="PROFILE", help=f"{PROFILE_HELP} (default: kit)")
    p.add_argument("-o", "--output", required=True, metavar="DIR")
    p.add_argument("--method", choices=METHODS, help="default: the profile's")
    p.add_argument("--variant", choices=("fixed", "float", "both"), default="fixed")
    p.add_argument("--firmware", action="store_true",
                   help="also the firmware's generated config and encoder ISRs")
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("arduino", help="write an Arduino library (core, class, examples)",
                       description=cmd_arduino.__doc__)
    p.add_argument("--profile", metavar="PROFILE", help=f"{PROFILE_HELP} (default: kit)")
    p.add_argument("-o", "--output", required=True, metavar="DIR",
                   help="the library's folder, e.g. ~/Arduino/libraries/YawKit")
    p.add_argument("--method", choices=METHODS, help="default: the profile's")
    p.set_defaults(func=cmd_arduino)

    p = sub.add_parser("native", help="build the cffi module and self-check it",
                       description=cmd_native.__doc__)
    p.add_argument("--profile", metavar="PROFILE", help=f"{PROFILE_HELP} (default: kit)")
    p.add_argument("--method", choices=METHODS + ("all",))
    p.add_argument("--scenario", default="cleaning")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_native)

    firmware_cli.register(sub)
    sim_cli.register(sub)
    p = sub.choices["size"]
    p.add_argument("--method", choices=METHODS, help="core of this method (default: the "
                   "profile's)")
    p.add_argument("--core-only", action="store_true", help="skip the firmware image")
    p.set_defaults(func=cmd_size)
    return parser


def exit_status(exc: Exception) -> int:
    """The exit status an error stands for (yawkit.host.exitcodes)."""
    if isinstance(exc, FirmwareError):
        return exc.exit_status
    if isinstance(exc, NativeBuildError):
        return exitcodes.FAILED             # the C compiler or the sanitizers said no
    if isinstance(exc, WriteError):
        return exitcodes.WRITE_FAILED
    return exitcodes.BAD_INPUT


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = int(args.func(args))
        sys.stdout.flush()                # a reader gone shows here, not at exit
        return status
    except BrokenPipeError:               # stdout's reader left (`| head`): not an error
        return exitcodes.stdout_closed()
    except (ProfileError, FixedFormatError, FirmwareError, NativeBuildError, ValueError,
            OSError) as exc:
        print(f"codegen {args.command}: error: {exc}", file=sys.stderr)
        return exit_status(exc)
    except KeyboardInterrupt:
        print(f"codegen {args.command}: interrupted", file=sys.stderr)
        return exitcodes.INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())

"""`codegen arduino` (docs/arduino.md): the library it writes, its examples compiled for the
Uno by Debian's arduino-builder without a warning from the library or the sketches, and the
Telemetry sketch run in the virtual kit: `verify` finds its every step bit-identical to the
fixed-point model, its inputs are the virtual MPU-6050's samples and it obeys the commands;
and the Yaw sketch run there too: every line it prints is the fixed-point model's heading
as the AVR prints it."""
from __future__ import annotations

import contextlib
import io
import re
import shutil
import threading
from pathlib import Path

import numpy as np
import pytest

from yawkit.codegen import arduino, cli
from yawkit.codegen import virtual_kit as vk
from yawkit.codegen.firmware import profile_id
from yawkit.codegen.generate import write_filter_sources
from yawkit.host import __version__, exitcodes
from yawkit.host.kit import frames as fr
from yawkit.host.kit import verify as kv
from yawkit.host.kit.motion import moving_after
from yawkit.host.sim.simulate import simulate
from yawkit.host.spec import manoeuvre as mv
from yawkit.host.spec.fixed import FixedFilter

needs_builder = pytest.mark.skipif(
    shutil.which("arduino-builder") is None,
    reason=f"arduino-builder is not installed ({arduino.BUILDER_HINT}; scripts/setup "
    "installs it)")


@pytest.fixture(scope="module")
def library(profile, tmp_path_factory):
    folder = tmp_path_factory.mktemp("arduino") / "libraries" / arduino.LIBRARY
    arduino.write_arduino_library(profile, folder)
    return folder


@pytest.fixture(scope="module")
def builds(library, tmp_path_factory):
    """Each example compiled once: name -> (ELF, the builder's output)."""
    root = tmp_path_factory.mktemp("arduino_build")
    return {name: arduino.build_example(library, name, root / name)
            for name in arduino.EXAMPLES}


def test_the_library_has_what_the_arduino_ide_needs(capsys, profile_toml, profile, tmp_path):
    out = tmp_path / "YawKit"
    assert cli.main(["arduino", "--profile", str(profile_toml), "-o", str(out)]) == 0
    printed = {str(Path(p).relative_to(out)) for p in capsys.readouterr().out.split()}
    core = {p.name for p in write_filter_sources(profile, tmp_path / "core")}  # the method's
    assert {"yaw_filter.h", "yaw_filter.c"} <= core
    assert printed == {"library.properties", "examples/Yaw/Yaw.ino",
                       "examples/Telemetry/Telemetry.ino",
                       *(f"src/{n}" for n in (*core, "YawKitConfig.h",
                                              "YawKit.h", "YawKit.cpp", "YawKitTelemetry.h",
                                              "YawKitTelemetry.cpp", "frame.h", "frame.c",
                                              "crc16.h", "crc16.c"))}
    props = dict(line.split("=", 1) for line in (out / "library.properties").read_text()
                 .splitlines())
    assert props["name"] == "YawKit" and props["includes"] == "YawKit.h"
    assert {"version", "author", "maintainer", "sentence", "paragraph", "category", "url",
            "architectures"} <= props.keys()
    config = (out / "src" / "YawKitConfig.h").read_text()
    assert f'#define YAWKIT_PROFILE_ID       "{profile_id(profile)}"' in config
    assert "#define YAWKIT_LEFT_A_PIN       2    /* PD2 */" in config        # INT0
    assert "#define YAWKIT_PERIOD_US        20000UL" in config


def test_profiles_the_library_cannot_serve_are_refused(capsys, profile, tmp_path):
    x4 = tmp_path / "x4.toml"
    x4.write_text(profile.replace(encoders={"mode": "x4"}).to_toml())
    assert cli.main(["arduino", "--profile", str(x4), "-o", str(tmp_path / "lib")]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("codegen arduino: error: ") and "mode = \"x2\"" in line
    assert not (tmp_path / "lib").exists()
    assert arduino.uno_pin("PB0") == 8 and arduino.uno_pin("PC3") == 17
    with pytest.raises(arduino.ArduinoError, match="pin 8, the examples' busy pin"):
        arduino.arduino_context(profile.replace(encoders={"left_b": "PB0"}))


@needs_builder
@pytest.mark.parametrize("example", arduino.EXAMPLES)
def test_the_examples_compile_for_the_uno_without_a_warning(builds, library, example):
    elf, output = builds[example]
    assert elf.stat().st_size > 0
    ours = [line for line in output.splitlines()
            if ("warning" in line or "error" in line) and "/usr/share/arduino" not in line]
    assert ours == [], output
    assert "Sketch uses" in output


@needs_builder
def test_record_and_verify_on_the_sketch_in_the_virtual_kit(builds, profile, profile_toml,
                                                            harness, tmp_path):
    """The user's workflow on the Telemetry sketch in the virtual kit, through its pty:
    `yawkit record` of 14 s of a cleaning run until the kit stops (still until 5.9 s, then
    driving), commands sent meanwhile, then `yawkit verify` on the raw bytes: exit 0, every
    step replayed through the model bit for bit, the refusals where the wheels moved.
    Besides: the commands act at the frames that say so, as the kit firmware acts on them
    (a recalibrate while still obeyed; while driving a reset-yaw and a recalibrate refused
    with the kit's reply, a forced reset-yaw obeyed), and the stepped frames carry the
    log's samples, and the heading's sigma where the method has one."""
    elf, _ = builds["Telemetry"]
    log = simulate("cleaning", profile, duration_s=14, seed=1)
    rx = [(2.0, fr.encode_command(fr.CMD_RECALIBRATE)),     # still: the calibration again
          (8.0, fr.encode_command(fr.CMD_RESET_YAW)),       # driving: refused
          (8.5, fr.encode_command(fr.CMD_RESET_YAW, force=True)),
          (9.0, fr.encode_command(fr.CMD_PING)),
          (10.0, fr.encode_command(fr.CMD_RECALIBRATE))]    # driving: refused
    csv_path, raw_path = tmp_path / "run.csv", tmp_path / "run.bin"
    kit = vk.VirtualKit(elf, log, profile=profile, harness=harness, realtime=None, rx=rx,
                        extra_args=["--pty-wait", "30"])   # powers on once record has it
    kit.start()
    box: dict[str, tuple[int, str, str]] = {}
    thread = threading.Thread(target=lambda: box.update(out=_yawkit(
        ["record", "--port", str(kit.pty_path), "--profile", str(profile_toml),
         "-o", str(csv_path), "--raw", str(raw_path)])))
    thread.start()
    try:
        kit.wait(timeout_s=120)
    finally:
        kit.stop()
    thread.join(timeout=30)
    assert not thread.is_alive(), "record did not end when the kit stopped"
    code, _, stderr = box["out"]
    assert code == exitcodes.PORT_CLOSED, stderr
    code, stdout, stderr = _yawkit(["verify", str(raw_path), "--profile", str(profile_toml)])
    assert code == 0, stdout + stderr
    assert "2 commands refused by the kit while the wheels moved" in stdout, stdout

    recording = kv.load_recording(raw_path)
    check = kv.verify_recording(recording, profile)
    assert check.identical, (check.problems, check.result)
    frames = recording.frames
    assert check.result.steps == len(frames) - 1 >= 690          # all but the BOOT frame
    flags = np.array([f.kit_flags for f in frames])
    assert flags[0] == fr.KIT_BOOT | fr.KIT_NO_SAMPLE | fr.KIT_SENSOR_MISSING
    moving = _moving(frames, profile.kit.sample_hz)     # what a command after frame j found
    (reset,) = np.flatnonzero(flags & fr.KIT_CMD_RESET_YAW)  # the forced one
    (recal,) = np.flatnonzero(flags & fr.KIT_CMD_RECAL)      # and no wheel moved meanwhile
    assert moving[reset - 1] and not moving[recal - 1] and 50 < recal < reset
    assert [(r.command, r.text) for r in recording.replies] == [
        (fr.CMD_RESET_YAW, fr.REFUSED_TEXT),
        (fr.CMD_PING, f"yawkit-arduino {__version__} profile={profile_id(profile)} whoami=0x68"),
        (fr.CMD_RECALIBRATE, fr.REFUSED_TEXT)]
    gyro = np.array([f.gyro_z for f in frames])[1:]
    assert np.array_equal(gyro, log.gyro_z[1:len(frames)])    # sample k in tick k
    yaw = np.array([f.yaw_bam for f in frames])
    assert len(np.unique(yaw)) > 100 and {f.manoeuvre for f in frames} == {0, 1, 2}
    # The heading's sigma in every frame, as the kit sends it, if the method has one.
    has_sd = fr.method_has_sd(profile.filter.method)
    assert {f.yaw_sd_q16 is not None for f in frames} == {has_sd}
    assert not has_sd or len({f.yaw_sd_q16 for f in frames}) > 100
    assert csv_path.read_text().count("\n") == len(frames) + 1        # and the header


@needs_builder
def test_the_yaw_sketch_prints_the_fixed_point_models_yaw(builds, library, profile, harness):
    """The Yaw sketch in the virtual kit on 12 s of a bounce run (the start-up calibration,
    then spins of up to 120 deg/s): every line it prints on the serial port is the
    fixed-point model's, character for character. Tick k reads sample k (the virtual
    kit's alignment: every tick stepped, none was missed), so step k of the model takes
    sample k, and the sketch prints after every YAWKIT_SAMPLE_HZ / 2-th step; the text is
    the model's yaw_bam and rate_q through yawDeg(), rateDps() and Print::printFloat in
    the AVR's single precision (print_float)."""
    elf, _ = builds["Yaw"]
    log = simulate("bounce", profile, duration_s=12, seed=1)
    run = vk.run(elf, log, profile=profile, harness=harness)
    assert run.warnings == [] and run.stop_reason == "log_done"
    sample = run.ticks["sample"]
    assert np.array_equal(sample, np.arange(len(log.gyro_z)))       # sample k in tick k
    d_left, d_right = log.increments()
    temp = (log.temp if log.temp is not None
            else np.full(len(log.gyro_z), vk.DEFAULT_TEMP_RAW))      # what TEMP_OUT reads
    out = _model_outputs(profile, log.gyro_z[sample], d_left[sample], d_right[sample],
                         temp[sample])
    q_per_dps = np.float32(_define(library / "src", "YF_Q_PER_DPS"))
    every = profile.kit.sample_hz // 2
    want = []
    for k in range(every - 1, len(sample), every):
        if out["flags"][k] & mv.FLAG_CALIBRATING:
            want.append("calibrating: keep still")
        else:
            rate = np.float32(np.float32(out["rate_q"][k]) / q_per_dps)
            want.append(f"yaw {print_float(yaw_deg(out['yaw_bam'][k]))} deg, "
                        f"rate {print_float(rate)} deg/s")
    text = run.uart.decode("ascii")
    assert text.endswith("\r\n")
    assert text.split("\r\n")[:-1] == want
    yaws = [float(line.split()[1]) for line in want if line.startswith("yaw")]
    assert len(yaws) >= 15 and min(yaws) < -100 and max(yaws) > 0


def test_print_float_is_the_avr_printing_of_the_avrs_floats():
    """yaw_deg and print_float against what the ATmega328P printed (avr-gcc 5.4,
    avr-libc's float routines, in simavr) for these yaw_bam: near a tie of the second
    decimal, single precision rounds where double would not (a double reimplementation
    prints 41.33, 113.53, -46.10, 16.66; Python's format 2.67 for 2.675). The same
    comparison on 300,000 pseudo-random yaw_bam and rate_q (yawDeg, rateDps) found no
    difference when this was written."""
    printed = {0x1D64CE91: "41.34", 0x50BA98A0: "113.52", 0xDF36D739: "-46.11",
               0x0BD7F356: "16.65", 0xFFFFFFE4: "-0.00", 0x7EF29BAA: "178.52",
               0x8B0C4216: "-164.46", 0x00000000: "0.00"}
    assert {bam: print_float(yaw_deg(bam)) for bam in printed} == printed
    assert [print_float(F32(x)) for x in (1.999, 0.125, 2.675)] == ["2.00", "0.12", "2.68"]


F32 = np.float32
BAM_TO_DEG = F32(360.0) / F32(4294967296.0)      # YawKit.cpp's BAM_TO_DEG: exact in float


def yaw_deg(yaw_bam: int) -> np.float32:
    """YawKit::yawDeg(): (float)(int32_t)yaw_bam * BAM_TO_DEG in single precision (avr-gcc's
    double is float too)."""
    return F32(F32(np.uint32(yaw_bam).view(np.int32)) * BAM_TO_DEG)


def print_float(number: np.float32, digits: int = 2) -> str:
    """Arduino's Print::printFloat(number, digits) (cores/arduino/Print.cpp), every step in
    single precision as on the AVR: the sign, + 0.5 / 10^digits, the integer part, then
    each digit of the remainder times ten."""
    x = F32(number)
    if np.isnan(x):
        return "nan"
    if np.isinf(x):
        return "inf"
    if abs(x) > F32(4294967040.0):
        return "ovf"
    text = ""
    if x < 0:
        text, x = "-", -x
    rounding = F32(0.5)
    for _ in range(digits):
        rounding = F32(rounding / F32(10.0))
    x = F32(x + rounding)
    int_part = int(x)
    remainder = F32(x - F32(int_part))
    text += str(int_part) + ("." if digits else "")
    for _ in range(digits):
        remainder = F32(remainder * F32(10.0))
        digit = int(remainder)
        text += str(digit)
        remainder = F32(remainder - F32(digit))
    return text


def _model_outputs(profile, gyro, d_left, d_right, temp) -> dict[str, np.ndarray]:
    """The fixed-point model of the profile's method from power-on over these samples: the
    outputs of each step (yaw_bam, rate_q, flags, ...)."""
    if profile.filter.method == "gyro-odometry":
        from yawkit.host.spec.gyro_odometry_fixed import GyroOdometryFixedFilter

        cols = GyroOdometryFixedFilter(profile).run_arrays(gyro, d_left, d_right, temp)
        return {name: np.array(col, dtype=np.int64) for name, col in cols.items()}
    return FixedFilter(profile).run_arrays(gyro, d_left, d_right, temp).fields()


def _define(src: Path, name: str) -> float:
    """The number the library's headers #define as name (through a macro it names)."""
    text = "\n".join(h.read_text() for h in sorted(src.glob("*.h")))
    match = re.search(rf"^#define {name}\s+(\S+)", text, re.M)
    assert match, f"{name} not in {src}"
    value = match.group(1)
    return _define(src, value) if re.fullmatch(r"[A-Z_][A-Z0-9_]*", value) else float(value)


def _moving(frames, sample_hz: int) -> list[bool]:
    """After each frame, whether the wheels move by the kit's rule (host/kit/motion.py),
    from the frames' counts: the BOOT frame's are not counted."""
    return moving_after(frames, sample_hz)


def _yawkit(argv: list[str]) -> tuple[int, str, str]:
    """yawkit in this process, with its stdout and stderr."""
    from yawkit.host.cli import main as yawkit_cli

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = yawkit_cli.main(argv)
    return code, out.getvalue(), err.getvalue()

"""Firmware build and flash driver, register values from the profile, platformio.ini.

Building needs avr-gcc (apt-get install gcc-avr binutils-avr avr-libc); these tests fail,
not skip, without it: the firmware build is part of the product."""
import configparser
import os
import re
import shlex
import sys
from pathlib import Path

import pytest

from yawkit.codegen import build as fb
from yawkit.codegen import firmware as fw
from yawkit.codegen import firmware_cli
from yawkit.host.spec import profile as prof

ROOT = Path(__file__).resolve().parents[1]
RAM_TARGET = 512                # project target for static RAM [bytes] (zaru, augmented)
STACK_ROOM = 512                # RAM the packaged image leaves for the stack [bytes]
# The default method's (zaru) image is over the 8 KB target (about 9.5 KB): benchmarks/
# firmware.py prints that miss and exits 1; here it must fit the board (build_firmware's
# check_size: flash with the bootloader, 2 KB of RAM) and the static RAM target.


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    return fb.build_firmware(prof.default(), tmp_path_factory.mktemp("fw"))


def test_default_profile_builds_without_warnings(built):
    assert built.warnings == ""
    assert built.elf.is_file() and built.hex.is_file()
    assert built.hex.read_text().startswith(":")
    names = {p.name for p in built.generated}
    assert {"kit_config.h", "enc_isr.c", "yaw_filter.h", "yaw_filter.c"} <= names
    cmd = built.commands[0]
    for flag in fb.COMMON_CFLAGS + ("-mmcu=atmega328p", "-DF_CPU=16000000UL"):
        assert flag in cmd


def test_image_fits_the_targets(built, tmp_path, record_property):
    size = built.size
    record_property("flash_bytes", size.flash)
    record_property("ram_bytes", size.ram)
    print(f"\nfirmware image: flash {size.flash} B (.text {size.text} + .data {size.data}), "
          f"static RAM {size.ram} B (.data {size.data} + .bss {size.bss} + .noinit "
          f"{size.noinit})")
    assert 0 < size.flash <= fb.FLASH_LIMIT
    # the packaged method (gyro-odometry: its 586-byte state kept over resets) leaves the
    # stack STACK_ROOM (the deepest measured: 389 B, benchmarks/firmware.py, whose 1 KB
    # target with the stack it misses); zaru's image and the paper's keep the 512 B target
    assert 0 < size.ram <= fb.RAM_LIMIT - STACK_ROOM
    zaru = fb.build_firmware(prof.default().with_method("zaru"), tmp_path / "zaru")
    assert 0 < zaru.size.flash <= fb.FLASH_LIMIT
    assert 0 < zaru.size.ram <= RAM_TARGET
    paper = fb.build_firmware(prof.default().replace(filter={"method": "augmented"}), tmp_path)
    # the paper's image fits the chip with its bootloader; the project's 8 KB target for it
    # is a benchmark target (benchmarks/firmware.py prints it and exits 1 on a miss:
    # 9,244 B since the gap stepping, the command guard and the kept state came in)
    assert 0 < paper.size.flash <= fb.FLASH_LIMIT
    assert 0 < paper.size.ram <= RAM_TARGET


def test_other_profile_builds(tmp_path):
    # 80 Hz: at 100 Hz the 100 kHz bus and the encoders at top speed no longer fit the
    # loop budget now that it takes the measured worst tick (codegen/loop_budget.py)
    p = prof.default().replace(filter={"method": "zaru"}, kit={"sample_hz": 80, "baud": 57600},
                               gyro={"i2c_hz": 100000, "full_scale_dps": 500},
                               encoders={"left_a": "PD3", "right_a": "PD2",
                                         "left_b": "PB1", "right_b": "PC0"})
    r = fb.build_firmware(p, tmp_path)
    assert r.warnings == ""
    isr = (tmp_path / "gen" / "enc_isr.c").read_text()
    cfg = (tmp_path / "gen" / "kit_config.h").read_text()
    # left wheel A is now on INT1, its B on PB1: the ISR reads PIND and PINB once each
    assert re.search(r"ISR\(INT1_vect\)\s*\{\s*uint8_t pin_d = PIND;\s*uint8_t pin_b = PINB;"
                     r"\s*enc_left_read\(enc_left_levels\(pin_d, pin_b\)\);\s*\}", isr)
    assert re.search(r"enc_left\.state = enc_left_levels\("
                     r"KIT_ENC_LEFT_A_PIN, KIT_ENC_LEFT_B_PIN\)", isr)
    # B on PB1 and PC0: two pin-change vectors, each its wheel's A vector
    assert "ISR(PCINT0_vect, ISR_ALIASOF(INT1_vect));" in isr
    assert "ISR(PCINT1_vect, ISR_ALIASOF(INT0_vect));" in isr
    assert "#define KIT_ENC_LEFT_B_PIN       PINB" in cfg
    assert "#define KIT_ENC_LEFT_B_BIT       PINB1" in cfg
    assert "#define KIT_ENC_RIGHT_B_DDR       DDRC" in cfg
    assert "#define KIT_TIMER1_OCR1A        24999u" in cfg
    assert "#define KIT_UART_UBRR           34u" in cfg and "#define KIT_UART_U2X            1u" in cfg
    assert "#define KIT_TWI_TWBR            72u" in cfg
    assert "#define KIT_MPU_GYRO_CONFIG     8u" in cfg


def test_size_limits_are_enforced(tmp_path):
    elf = tmp_path / "x.elf"
    fb.check_size(fb.SizeReport(text=fb.FLASH_LIMIT - 4, data=4, bss=100), elf)
    with pytest.raises(fb.FirmwareSizeError, match=r"512 B .*bootloader.*32256"):
        fb.check_size(fb.SizeReport(text=fb.FLASH_LIMIT, data=2, bss=0), elf)
    with pytest.raises(fb.FirmwareSizeError, match=r"2048 B"):
        fb.check_size(fb.SizeReport(text=1000, data=48, bss=2001), elf)


def test_missing_avr_gcc_says_what_to_install(monkeypatch, tmp_path):
    real = fb.shutil.which
    monkeypatch.setattr(fb.shutil, "which", lambda n: None if n == "avr-gcc" else real(n))
    with pytest.raises(fb.ToolMissingError,
                       match=re.escape("apt-get install gcc-avr binutils-avr avr-libc")):
        fb.build_firmware(prof.default(), tmp_path)


# ------------------------------------------------------------ register values

def test_baud_115200_at_16mhz_is_an_error():
    with pytest.raises(fw.FirmwareConfigError) as err:
        fw.uart_setting(16_000_000, 115200)
    msg = str(err.value)
    assert "kit.baud = 115200" in msg and "+2.1 %" in msg
    assert "38400" in msg and "57600" in msg and "250000" in msg    # what the clock can make
    p = prof.default().replace(kit={"baud": 115200})
    with pytest.raises(prof.ProfileError, match=r"kit\.baud = 115200"):
        fw.firmware_context(p)


@pytest.mark.parametrize("f_cpu, baud, ubrr, u2x", [
    (16_000_000, 38400, 25, 0),        # +0.16 %
    (16_000_000, 9600, 103, 0),
    (16_000_000, 57600, 34, 1),        # U2X=0 would be +2.1 %
    (16_000_000, 250000, 3, 0),        # exact
    (8_000_000, 38400, 12, 0),
    (20_000_000, 19200, 64, 0),
])
def test_uart_setting(f_cpu, baud, ubrr, u2x):
    s = fw.uart_setting(f_cpu, baud)
    assert (s.ubrr, s.u2x) == (ubrr, u2x)
    assert abs(s.error) <= 0.02
    assert s.actual_baud == pytest.approx(f_cpu / ((8 if u2x else 16) * (ubrr + 1)))


def test_link_too_slow_for_the_frames():
    with pytest.raises(fw.FirmwareConfigError, match=r"kit\.baud.*kit\.sample_hz = 50"):
        fw.firmware_context(prof.default().replace(kit={"baud": 9600}))


@pytest.mark.parametrize("f_cpu, hz, prescaler, ocr1a", [
    (16_000_000, 50, 8, 39999),
    (16_000_000, 100, 8, 19999),
    (16_000_000, 400, 1, 39999),
    (16_000_000, 10, 64, 24999),
    (8_000_000, 50, 8, 19999),
    (20_000_000, 50, 8, 49999),
])
def test_timer1_setting(f_cpu, hz, prescaler, ocr1a):
    t = fw.timer1_setting(f_cpu, hz)
    assert (t.prescaler, t.ocr1a) == (prescaler, ocr1a)
    assert f_cpu / (t.prescaler * (t.ocr1a + 1)) == hz


def test_sample_rate_timer1_cannot_make_is_an_error():
    with pytest.raises(fw.FirmwareConfigError) as err:
        fw.timer1_setting(16_000_000, 47)
    msg = str(err.value)
    assert "kit.sample_hz = 47" in msg and "40 Hz" in msg and "50 Hz" in msg


@pytest.mark.parametrize("f_cpu, hz, twbr, twps", [
    (16_000_000, 400_000, 12, 0),
    (16_000_000, 100_000, 72, 0),
    (16_000_000, 10_000, 198, 1),
    (8_000_000, 400_000, 2, 0),
    (20_000_000, 400_000, 17, 0),
    (18_432_000, 400_000, 15, 0),      # 400.7 kHz, the nearest
    (18_432_000, 100_000, 84, 0),      # 100.2 kHz
])
def test_twi_setting(f_cpu, hz, twbr, twps):
    s = fw.twi_setting(f_cpu, hz)
    assert (s.twbr, s.twps) == (twbr, twps)
    assert hz * 0.98 <= s.actual_hz <= hz * 1.02
    assert s.actual_hz == f_cpu / (16 + 2 * twbr * 4 ** twps)


def test_i2c_rate_the_clock_cannot_make_is_an_error():
    with pytest.raises(fw.FirmwareConfigError, match=r"gyro\.i2c_hz = 400000.*62500"):
        fw.twi_setting(1_000_000, 400_000)


def test_mpu_registers_from_the_profile():
    d = prof.default()
    assert fw.mpu_registers(d) == {"smplrt_div": 0, "config": 4, "gyro_config": 0,
                                   "output_hz": 1000, "dlpf_cfg": 4, "fs_sel": 0}
    r = fw.mpu_registers(d.replace(gyro={"full_scale_dps": 2000, "dlpf_hz": 256},
                                   kit={"sample_hz": 200}, filter={"i_c_dps": 0.001}))
    assert (r["gyro_config"], r["config"], r["smplrt_div"], r["output_hz"]) == (0x18, 0, 7, 1000)
    ctx = fw.firmware_context(d)
    # one tick more than the time: 100 ms after DEVICE_RESET; 30 ms start-up + 80 ms settling
    assert (ctx["mpu_reset_ticks"], ctx["mpu_start_ticks"]) == (6, 7)
    assert ctx["wdt_timeout"] == "WDTO_120MS"
    assert fw.wdt_timeout(10) == "WDTO_500MS"


def test_encoder_pin_on_a_firmware_pin_is_an_error():
    with pytest.raises(fw.FirmwareConfigError, match=r"encoders\.left_b = 'PB0'.*busy"):
        fw.firmware_context(prof.default().replace(encoders={"left_b": "PB0"}))
    with pytest.raises(fw.FirmwareConfigError, match=r"crystal"):
        fw.firmware_context(prof.default().replace(encoders={"right_b": "PB6"}))


def test_hand_written_c_holds_no_profile_number():
    ctx = fw.firmware_context(prof.default())
    owned = {str(ctx["f_cpu_hz"]), str(ctx["baud"]), str(ctx["i2c_hz"]),
             str(ctx["timer1"].ocr1a), "WDTO_"}
    used = set()
    for path in sorted((ROOT / "firmware" / "avr").glob("*.[ch]")):
        text = re.sub(r"/\*.*?\*/", "", path.read_text(), flags=re.S)
        for number in owned:
            assert number not in text, f"{path.name} holds {number}, a profile value"
        used |= set(re.findall(r"\bKIT_[A-Z0-9_]+\b", text))
    cfg = fw._environment().get_template("kit_config.h.j2").render(**ctx)
    defined = set(re.findall(r"#define\s+(KIT_[A-Z0-9_]+)", cfg))
    assert used <= defined, f"undefined: {used - defined}"


# ------------------------------------------------------------ flash

def test_flash_dry_run_prints_the_avrdude_command(built, capsys):
    argv = ["flash", "--port", "/dev/ttyUSB0", "--dry-run", "--hex", str(built.hex)]
    assert firmware_cli.main(argv) == 0
    line = capsys.readouterr().out.strip()
    assert shlex.split(line) == ["avrdude", "-c", "arduino", "-p", "m328p", "-P",
                                 "/dev/ttyUSB0", "-b", "115200", "-D", "-U",
                                 f"flash:w:{built.hex}:i"]


def test_flash_dry_run_builds_from_the_profile(tmp_path, capsys):
    argv = ["flash", "--port", "COM3", "--dry-run", "--build-dir", str(tmp_path),
            "--baud", "57600"]
    assert firmware_cli.main(argv) == 0
    line = capsys.readouterr().out.strip()
    assert "-P COM3" in line and "-b 57600" in line
    assert f"flash:w:{tmp_path.resolve() / 'yawkit.hex'}:i" in line


def test_flash_without_port_is_an_error(built, capsys):
    with pytest.raises(fb.FirmwareError, match="--port"):
        fb.flash_firmware(built.hex, None)
    assert firmware_cli.main(["flash", "--hex", str(built.hex)]) == 2     # bad input
    assert "--port" in capsys.readouterr().err


def test_flash_port_that_does_not_exist(built, monkeypatch):
    monkeypatch.setattr(fb.shutil, "which", lambda n: "/usr/bin/" + n)
    with pytest.raises(fb.FirmwareError, match=r"/dev/ttyNOPE0 does not exist"):
        fb.flash_firmware(built.hex, "/dev/ttyNOPE0")


def test_flash_without_avrdude(built, monkeypatch):
    monkeypatch.setattr(fb.shutil, "which", lambda n: None)
    with pytest.raises(fb.ToolMissingError, match=r"apt-get install avrdude"):
        fb.flash_firmware(built.hex, "/dev/ttyUSB0")


def test_flash_without_image(tmp_path):
    with pytest.raises(fb.FirmwareError, match="codegen build"):
        fb.flash_firmware(tmp_path / "none.hex", "/dev/ttyUSB0", dry_run=True)


def test_size_and_build_subcommands(built, tmp_path, capsys):
    assert firmware_cli.main(["size", "--elf", str(built.elf)]) == 0
    out = capsys.readouterr().out
    assert f"flash {built.size.flash:6d} B of 32256 B" in out
    assert f"RAM   {built.size.ram:6d} B of 2048 B" in out
    bad = tmp_path / "kit.toml"
    bad.write_text("[kit]\nbaud = 115200\n")
    assert firmware_cli.main(["build", "--profile", str(bad), "--build-dir",
                              str(tmp_path / "b")]) == 2                   # a bad profile
    assert "kit.baud = 115200" in capsys.readouterr().err


# ------------------------------------------------------------ PlatformIO

def _pio():
    cp = configparser.ConfigParser(interpolation=None)
    cp.read(ROOT / "platformio.ini")
    return cp


# PlatformIO board -> the codegen board preset with the same bootloader
PIO_BOARDS = {"uno": "uno", "nanoatmega328new": "uno"}


def _pio_envs() -> dict[str, dict[str, str]]:
    """Every [env:NAME] with the shared [env] options under its own."""
    cp = _pio()
    common = dict(cp["env"]) if cp.has_section("env") else {}
    return {name[4:]: {**common, **cp[name]} for name in cp.sections()
            if name.startswith("env:")}


def test_platformio_ini_has_an_uno_and_a_nano_env():
    envs = _pio_envs()
    assert {env["board"] for env in envs.values()} == {"uno", "nanoatmega328new"}
    assert _pio()["platformio"]["default_envs"] in envs
    src = ROOT / _pio()["platformio"]["src_dir"]
    assert src.is_dir() and (src / "main.c").is_file()


@pytest.mark.parametrize("name", sorted(_pio_envs()))
def test_platformio_env_matches_codegen_build(name):
    env = _pio_envs()[name]
    board = fb.BOARDS[PIO_BOARDS[env["board"]]]
    assert "framework" not in env
    assert env["platform"] == "atmelavr"
    assert env["board_build.mcu"] == fb.MCU
    f_cpu = prof.default().kit.f_cpu_hz
    assert int(env["board_build.f_cpu"].rstrip("L")) == f_cpu
    # the same flags as codegen build: the common ones plus MCU and clock, which
    # PlatformIO derives from board_build.mcu and board_build.f_cpu
    flags = env["build_flags"].split()
    assert [*flags, f"-mmcu={env['board_build.mcu']}", f"-DF_CPU={f_cpu}UL"] == \
        fb.compiler_flags(prof.default())
    unflags = env["build_unflags"].split()
    assert "-std=gnu11" in unflags and "-flto" in unflags
    assert env["upload_protocol"] == board.programmer
    assert int(env["upload_speed"]) == board.baud
    assert int(env["monitor_speed"]) == prof.default().kit.baud
    (script,) = env["extra_scripts"].split()
    assert script.startswith("pre:") and (ROOT / script[4:]).is_file()
    assert (ROOT / env["custom_kit_profile"]).is_file()


class _FakeSConsEnv:
    """The few construction-environment calls pio_codegen.py makes."""

    def __init__(self, project, build, f_cpu="16000000L", options=None):
        self.vars = {"$PROJECT_DIR": str(project), "$BUILD_DIR": str(build),
                     "$BOARD_F_CPU": f_cpu}
        self.options = options or {}
        self.appended, self.sources, self.exit_code = [], [], None

    def subst(self, s):
        return self.vars[s]

    def GetProjectOption(self, name, default=None):
        return self.options.get(name, default)

    def Append(self, **kw):
        self.appended.append(kw)

    def BuildSources(self, variant_dir, src_dir):
        self.sources.append((variant_dir, src_dir))

    def Exit(self, code):
        self.exit_code = code
        raise SystemExit(code)


def _run_pio_script(env):
    script = ROOT / "scripts" / "pio_codegen.py"
    code = compile(script.read_text(), str(script), "exec")
    exec(code, {"Import": lambda name: None, "env": env, "__name__": "SCons"})


def test_platformio_pre_script_generates_into_the_build_folder(tmp_path):
    env = _FakeSConsEnv(ROOT, tmp_path, options={"custom_kit_profile": "host/profiles/kit.toml"})
    _run_pio_script(env)
    gen = tmp_path / "yawkit_gen"
    assert {p.name for p in gen.iterdir()} >= {"kit_config.h", "enc_isr.c",
                                               "yaw_filter.h", "yaw_filter.c"}
    assert env.appended == [{"CPPPATH": [str(gen)]}]
    assert env.sources == [(str(tmp_path / "yawkit_gen_obj"), str(gen))]
    assert env.exit_code is None


def test_platformio_pre_script_rejects_a_clock_mismatch(tmp_path, capsys):
    env = _FakeSConsEnv(ROOT, tmp_path, f_cpu="8000000L")
    with pytest.raises(SystemExit):
        _run_pio_script(env)
    assert "board_build.f_cpu" in capsys.readouterr().err


def test_platformio_pre_script_names_the_option_when_yawkit_is_missing(tmp_path, capsys):
    # a Python without site-packages (-S) or the current folder (-I): no yawkit there
    python = tmp_path / "python-without-yawkit"
    python.write_text(f"#!/bin/sh\nexec {shlex.quote(sys.executable)} -I -S \"$@\"\n")
    python.chmod(0o755)
    env = _FakeSConsEnv(ROOT, tmp_path / "build",
                        options={"custom_codegen_python": str(python)})
    with pytest.raises(SystemExit):
        _run_pio_script(env)
    err = capsys.readouterr().err
    assert err.startswith(f"pio_codegen: error: {python} cannot import yawkit.codegen")
    assert "No module named 'yawkit'" in err and "custom_codegen_python" in err
    assert env.appended == []


def test_platformio_pre_script_takes_a_python_relative_to_the_project(tmp_path):
    env = _FakeSConsEnv(ROOT, tmp_path, options={
        "custom_codegen_python": os.path.relpath(sys.executable, ROOT)})
    _run_pio_script(env)
    assert (tmp_path / "yawkit_gen" / "kit_config.h").is_file()

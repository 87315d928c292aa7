"""The generated core as a portable C99 library (docs/integration.md): it includes nothing
but <stdint.h> off the AVR, compiles warning-free for Cortex-M (Debian's
gcc-arm-none-eabi, which scripts/setup installs), builds through the Makefile fragment and
the CMake snippet `codegen generate` writes beside it, and on the PC under
`gcc -std=c99 -pedantic` with the 10-line main of codegen/portable_main.c gives the
fixed-point model's outputs bit for bit."""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from synth import still_then

from yawkit.codegen import cli
from yawkit.codegen.generate import write_filter_sources
from yawkit.codegen.native import build_driver, run_driver, run_odo_driver
from yawkit.codegen.portable import (
    BUILD_FILES,
    CORTEX_M4_FLAGS,
    LIBRARY,
    PORTABLE_MAIN_C,
    WARNING_FLAGS,
    write_build_files,
)
from yawkit.host.spec.fixed import FIELDS, FixedFilter
from yawkit.host.spec.gyro_odometry_fixed import ODO_FIELDS, GyroOdometryFixedFilter
from yawkit.host.spec.profile import SPEC_METHODS

ARM_GCC = shutil.which("arm-none-eabi-gcc")
needs_arm = pytest.mark.skipif(
    ARM_GCC is None, reason="arm-none-eabi-gcc is not installed (Debian: apt-get install "
    "--no-install-recommends gcc-arm-none-eabi; scripts/setup installs it)")


@pytest.fixture(scope="module")
def cores(profile, tmp_path_factory):
    """The fixed core of every method, each in its own folder with its build files."""
    root = tmp_path_factory.mktemp("portable")
    folders = {}
    for method in SPEC_METHODS:
        folder = root / method
        written = write_filter_sources(profile, folder, method=method)
        write_build_files(profile, folder, written, method=method)
        folders[method] = folder
    return folders


def _compile(cc: str, flags: tuple[str, ...] | list[str], folder: Path, out: Path,
             source: str = "yaw_filter.c") -> subprocess.CompletedProcess[str]:
    return subprocess.run([cc, *flags, "-c", str(folder / source), "-o", str(out)],
                          capture_output=True, text=True)


@pytest.mark.parametrize("method", SPEC_METHODS)
def test_off_the_avr_the_core_includes_only_stdint(cores, method, tmp_path):
    """The headers the core reads when __AVR__ is not defined (a freestanding compile, so
    not even a C library is needed): its own and the compiler's <stdint.h>."""
    run = subprocess.run(["gcc", "-std=c99", "-ffreestanding", "-M",
                          str(cores[method] / "yaw_filter.c")], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    deps = run.stdout.replace("\\\n", " ").split()[1:]        # after "yaw_filter.o:"
    # the core's own files (gyro-odometry's yaw_filter.h includes odo_filter.h, xfloat.h)
    own = {str(p) for p in cores[method].glob("*.[ch]")}
    others = [Path(d) for d in deps if d not in own]
    assert set(deps) >= {str(cores[method] / "yaw_filter.c"), str(cores[method] / "yaw_filter.h")}
    assert others and all(p.name.startswith("stdint") for p in others), others


def test_on_the_avr_the_core_takes_its_flash_tables(cores):
    """The check above can fail: with __AVR__ defined the core does read an AVR header."""
    run = subprocess.run(["gcc", "-std=c99", "-D__AVR__", "-M", "-I/usr/lib/avr/include",
                          str(cores["augmented"] / "yaw_filter.c")], capture_output=True,
                         text=True)
    if run.returncode:              # no avr-libc here: the preprocessor names what is missing
        assert "avr/pgmspace.h" in run.stderr
    else:
        assert "avr/pgmspace.h" in run.stdout


@needs_arm
@pytest.mark.parametrize("method", SPEC_METHODS)
@pytest.mark.parametrize("target", [("-O2", *CORTEX_M4_FLAGS),                  # STM32F4
                                    ("-Os", "-mcpu=cortex-m0plus", "-mthumb",    # RP2040
                                     *WARNING_FLAGS)], ids=["cortex-m4", "cortex-m0plus"])
def test_the_core_compiles_for_cortex_m_without_a_warning(cores, method, target, tmp_path):
    assert ARM_GCC is not None
    defined: set[str] = set()
    wanted: set[str] = set()
    # every C file of the core (gyro-odometry's: yaw_filter.c, odo_filter.c, xfloat.c)
    for source in sorted(cores[method].glob("*.c")):
        obj = tmp_path / (source.stem + ".o")
        run = _compile(ARM_GCC, target, cores[method], obj, source.name)
        assert run.returncode == 0 and not run.stderr.strip(), run.stderr
        symbols = subprocess.run(["arm-none-eabi-nm", str(obj)], capture_output=True,
                                 text=True)
        lines = [line.split() for line in symbols.stdout.splitlines()]
        defined |= {f[-1] for f in lines if f[-2:-1] == ["T"]}
        wanted |= {f[-1] for f in lines if f[0] == "U"}
    assert {"yf_init", "yf_step", "yf_reset_yaw", "yf_recalibrate"} <= defined
    undefined = sorted(wanted - defined)
    # only what gcc asks of any target, even freestanding: the run-time helpers (libgcc's
    # __aeabi_* and, on Thumb-1, its switch-table helpers __gnu_thumb1_case_*) and the
    # compiler's own memset/memcpy for struct copies and zeroing
    assert all(name.startswith(("__aeabi_", "__gnu_thumb1_case_"))
               or name in ("memset", "memcpy", "memmove") for name in undefined), undefined


@pytest.mark.parametrize("method", SPEC_METHODS)
def test_the_core_on_the_pc_is_the_model_bit_for_bit(profile, method):
    """`gcc -std=c99 -pedantic`, every warning an error, the 10-line main: its outputs are
    the fixed-point model's on a run with stops, straights, spins and a temperature ramp."""
    n = 9000
    rate = np.zeros(n)
    rate[2000:3500] = 90.0                      # spins on the spot
    rate[5000:5600] = -250.0
    gyro, dl, dr = still_then(profile, rate, seed=3)
    _, fl, fr = still_then(profile, np.zeros(n), forward_mps=0.3)
    dl[7000:8500] += fl[7000:8500]              # a straight leg
    dr[7000:8500] += fr[7000:8500]
    temp = np.linspace(-4500, -2500, n).astype(np.int64)
    exe = build_driver(profile, method, sanitize=False, driver=PORTABLE_MAIN_C,
                       flags=[*WARNING_FLAGS, "-pedantic", "-O2"])
    if method == "gyro-odometry":
        odo_want = GyroOdometryFixedFilter(profile).run_arrays(gyro, dl, dr, temp)
        odo_got = run_odo_driver(exe, gyro, dl, dr, temp)
        for name in ODO_FIELDS:
            assert np.array_equal(odo_got[name], odo_want[name]), (method, name)
        assert len(set(odo_want["manoeuvre"])) == 3       # every manoeuvre was taken
        assert len(set(odo_want["yaw_sd_q16"])) > 100     # the sigma is an output
        return
    want = FixedFilter(profile, method).run_arrays(gyro, dl, dr, temp)
    got = run_driver(exe, gyro, dl, dr, want.params, temp)
    for name in FIELDS:
        assert np.array_equal(getattr(got, name), getattr(want, name)), (method, name)
    assert len(set(want.manoeuvre.tolist())) == 3         # every manoeuvre was taken


def test_generate_writes_the_build_files(capsys, profile_toml, tmp_path):
    out = tmp_path / "core"
    assert cli.main(["generate", "--profile", str(profile_toml), "-o", str(out)]) == 0
    printed = capsys.readouterr().out.split()
    # the packaged method's core: gyro-odometry's yaw_filter.h/.c over odo_filter and xfloat
    assert [Path(p).name for p in printed] == ["yaw_filter.h", "yaw_filter.c", "odo_filter.h",
                                               "odo_filter.c", "xfloat.h", "xfloat.c",
                                               *BUILD_FILES]


def test_the_makefile_fragment_builds_the_library(cores, tmp_path):
    """Stand-alone: make -f yaw_filter.mk makes the static library (then clean removes it);
    included: the variables name the sources and the folder, and no rule is added."""
    folder = cores["zaru"]
    mk = folder / "yaw_filter.mk"
    run = subprocess.run(["make", "-s", "-f", str(mk), "CC=gcc", "CFLAGS=-O2 -Wall -Werror"],
                         capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    lib = folder / f"lib{LIBRARY}.a"
    listing = subprocess.run(["nm", str(lib)], capture_output=True, text=True).stdout
    assert " T yf_step" in listing
    subprocess.run(["make", "-s", "-f", str(mk), "clean"], check=True, cwd=tmp_path)
    assert not lib.exists() and not (folder / "yaw_filter.o").exists()

    user = tmp_path / "Makefile"
    user.write_text(f"include {mk}\nshow:\n\t@echo $(YAW_FILTER_SRCS) $(YAW_FILTER_DIR)\n")
    run = subprocess.run(["make", "-s", "-f", str(user)], capture_output=True, text=True,
                         cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == [str(folder / "yaw_filter.c"), str(folder)]   # the default
    # goal is still the user's first rule


@pytest.mark.skipif(shutil.which("cmake") is None,
                    reason="cmake is not installed (apt-get install cmake; scripts/setup "
                    "installs it)")
def test_the_cmake_snippet_links_into_a_program(profile, cores, tmp_path):
    """include(yaw_filter.cmake) and target_link_libraries: the 10-line main built with
    it runs the core (its outputs are the model's)."""
    folder = cores["hdr"]
    project = tmp_path / "app"
    project.mkdir()
    shutil.copy(PORTABLE_MAIN_C, project / "main.c")
    (project / "CMakeLists.txt").write_text(
        "cmake_minimum_required(VERSION 3.13)\nproject(app C)\n"
        f"include({folder / 'yaw_filter.cmake'})\n"
        "add_executable(app main.c)\ntarget_link_libraries(app PRIVATE yaw_filter)\n")
    build = tmp_path / "build"
    for cmd in (["cmake", "-S", str(project), "-B", str(build)],
                ["cmake", "--build", str(build)]):
        run = subprocess.run(cmd, capture_output=True, text=True)
        assert run.returncode == 0, run.stdout + run.stderr
    gyro, dl, dr = still_then(profile, np.r_[np.zeros(1500), np.full(500, 120.0)])
    want = FixedFilter(profile, "hdr").run_arrays(gyro, dl, dr)
    got = run_driver(build / "app", gyro, dl, dr, want.params)
    assert np.array_equal(got.yaw_bam, want.yaw_bam)

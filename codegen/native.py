"""The generated filter C compiled for the PC: a cffi extension (step and batch API) and a
stand-alone driver for sanitizer runs. Builds are cached in the build folder under a hash
of the generated sources and flags, so a change of profile or template rebuilds and
nothing else does."""
from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from yawkit.host.spec.fixed import FIELDS, FixedStep, FixedTrace
from yawkit.host.spec.fixed_format import fixed_params
from yawkit.host.spec.profile import Profile

from .generate import write_filter_sources
from .paths import cache_root

CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Wconversion"]
# Warnings are errors only where asked (the tests: YAWKIT_NATIVE_STRICT=1, or strict=True):
# a user's CPython headers or compiler may warn where ours do not, and a build that fails
# for a warning would leave them the slow Python.
STRICT_ENV = "YAWKIT_NATIVE_STRICT"
STRICT_FLAGS = ["-Werror"]
DRIVER_C = Path(__file__).parent / "native_driver.c"
FLOAT_DRIVER_C = Path(__file__).parent / "native_driver_float.c"

CDEF = """
typedef struct { ...; } yf_state_t;
typedef struct {
    uint32_t yaw_bam; int32_t bias_q; int32_t rate_q;
    uint16_t atten_q15; uint8_t manoeuvre; uint8_t flags;
} yf_output_t;
void yf_init(yf_state_t *state);
void yf_step(yf_state_t *state, int16_t gyro_lsb, int16_t d_left_ticks,
             int16_t d_right_ticks, int16_t temp_lsb, yf_output_t *out);
void yf_reset_yaw(yf_state_t *state);
void yf_recalibrate(yf_state_t *state);
void yf_run_batch(yf_state_t *state, const int16_t *gyro, const int16_t *d_left,
                  const int16_t *d_right, const int16_t *temp, size_t n, uint32_t *yaw_bam,
                  int32_t *bias_q, int32_t *rate_q, uint16_t *atten_q15, uint8_t *manoeuvre,
                  uint8_t *flags);
"""

BATCH_C = """
#include <stddef.h>
#include "yaw_filter.h"
void yf_run_batch(yf_state_t *state, const int16_t *gyro, const int16_t *d_left,
                  const int16_t *d_right, const int16_t *temp, size_t n, uint32_t *yaw_bam,
                  int32_t *bias_q, int32_t *rate_q, uint16_t *atten_q15, uint8_t *manoeuvre,
                  uint8_t *flags)
{
    yf_output_t out;
    for (size_t i = 0; i < n; i++) {
        yf_step(state, gyro[i], d_left[i], d_right[i], temp[i], &out);
        yaw_bam[i] = out.yaw_bam;
        bias_q[i] = out.bias_q;
        rate_q[i] = out.rate_q;
        atten_q15[i] = out.atten_q15;
        manoeuvre[i] = out.manoeuvre;
        flags[i] = out.flags;
    }
}
"""


class NativeBuildError(RuntimeError):
    """The C compiler or cffi failed; the message carries the compiler's output."""


# Said with a failed build of what the host tools run (host/compare/peers.py warns with it).
INSTALL_HINT = ("the compiled filters need a C compiler and the Python headers (e.g. "
                "`apt-get install gcc python3-dev`); YAWKIT_PURE_PYTHON=1 runs the Python "
                "and silences this warning")


def _with_hint(exc: BaseException | str) -> NativeBuildError:
    return NativeBuildError(f"{exc}; {INSTALL_HINT}")


def build_root() -> Path:
    return cache_root()


def strict_build(strict: bool | None = None) -> bool:
    """strict, else whether $YAWKIT_NATIVE_STRICT asks for warnings as errors."""
    if strict is not None:
        return strict
    return os.environ.get(STRICT_ENV, "") not in ("", "0")


def with_strictness(flags: list[str], strict: bool | None = None) -> list[str]:
    """flags, with -Werror when the build is strict."""
    return [*flags, *STRICT_FLAGS] if strict_build(strict) else list(flags)


def c_compiler() -> list[str]:
    """The compiler command cffi's build runs (setuptools: $CC, else Python's own CC)."""
    return shlex.split(os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc")


_accepted: dict[tuple[str, str], bool] = {}     # (compiler, flag) -> it takes the flag


def compiler_accepts(flag: str) -> bool:
    """Whether the C compiler compiles a trivial file with flag silently (no error, no
    warning such as clang's "optimization flag ... is not supported")."""
    cc = c_compiler()
    key = (" ".join(cc), flag)
    if key not in _accepted:
        with tempfile.TemporaryDirectory(prefix="yawkit-probe-") as tmp:
            (Path(tmp) / "probe.c").write_text("int yawkit_probe(void) { return 0; }\n")
            try:
                plain, result = (subprocess.run([*cc, *extra, "-c", "probe.c", "-o", "probe.o"],
                                                cwd=tmp, capture_output=True, text=True)
                                 for extra in ([], [flag]))
            except OSError:       # no compiler at all: the build itself reports it
                return True
        if plain.returncode or plain.stderr.strip():   # a broken compiler: the build says so
            return True
        _accepted[key] = result.returncode == 0 and not result.stderr.strip()
    return _accepted[key]


def _usable_flags(flags: list[str], what: str) -> list[str]:
    """flags without the optional ones the compiler rejects (each said in a warning); a
    strict build (-Werror) keeps them all, so that a rejected flag fails it."""
    if any(f in STRICT_FLAGS for f in flags):
        return list(flags)
    usable = []
    for flag in flags:
        if flag in OPTIONAL_FLAGS and not compiler_accepts(flag):
            warnings.warn(f"building {what}: the C compiler ({' '.join(c_compiler())}) "
                          f"rejects {flag}; building without it", RuntimeWarning, stacklevel=4)
            continue
        usable.append(flag)
    return usable


def _drop_scratch(scratch: Path) -> None:
    """Remove a scratch folder of generated sources, and src/ above it once empty."""
    shutil.rmtree(scratch, ignore_errors=True)
    try:
        scratch.parent.rmdir()
    except OSError:         # another build's scratch folder is in it (or it is gone)
        pass


def _digest(*parts: str | bytes) -> str:
    h = hashlib.sha256()
    for part in parts:
        h.update(part.encode() if isinstance(part, str) else part)
    return h.hexdigest()[:16]


def _generated(profile: Profile, method: str | None, folder: Path,
               variant: str = "fixed") -> tuple[Path, str]:
    """Generate into a scratch folder; returns it and a hash of what it holds."""
    paths = write_filter_sources(profile, folder, method=method, variant=variant)
    return folder, _digest(*(p.read_bytes() for p in paths))


@dataclass
class NativeFilter:
    """The generated C behind the same API as yawkit.host.spec.fixed.FixedFilter."""
    module: Any               # the cffi extension module (ffi, lib)
    profile: Profile
    method: str

    def __post_init__(self) -> None:
        self.ffi = self.module.ffi
        self.lib = self.module.lib
        self.params = fixed_params(self.profile, self.method)
        self.state = self.ffi.new("yf_state_t *")
        self.out = self.ffi.new("yf_output_t *")
        self.reset()

    @property
    def state_size(self) -> int:
        return self.ffi.sizeof("yf_state_t")

    def reset(self) -> None:
        self.lib.yf_init(self.state)

    def reset_yaw(self) -> None:
        self.lib.yf_reset_yaw(self.state)

    def recalibrate(self) -> None:
        self.lib.yf_recalibrate(self.state)

    def step(self, gyro_lsb: int, d_left_ticks: int, d_right_ticks: int,
             temp_lsb: int = 0) -> FixedStep:
        self.lib.yf_step(self.state, gyro_lsb, d_left_ticks, d_right_ticks, temp_lsb, self.out)
        o = self.out
        return FixedStep(o.yaw_bam, o.bias_q, o.rate_q, o.atten_q15, o.manoeuvre, o.flags)

    def run_arrays(self, gyro_lsb: np.ndarray, d_left: np.ndarray,
                   d_right: np.ndarray, temp_lsb: np.ndarray | None = None) -> FixedTrace:
        """Batch API from the current state; inputs must fit int16 (checked)."""
        temps = np.zeros(len(gyro_lsb), dtype=np.int16) if temp_lsb is None else temp_lsb
        return self.run_int16(*(_int16(name, a) for name, a in
                                (("gyro_lsb", gyro_lsb), ("d_left", d_left),
                                 ("d_right", d_right), ("temp_lsb", temps))))

    def run_int16(self, gyro: np.ndarray, d_left: np.ndarray, d_right: np.ndarray,
                  temp: np.ndarray) -> FixedTrace:
        """run_arrays of inputs already contiguous int16."""
        inputs = (gyro, d_left, d_right, temp)
        n = len(inputs[0])
        outs: dict[str, np.ndarray] = {"yaw_bam": np.empty(n, np.uint32), "bias_q": np.empty(n, np.int32),
                "rate_q": np.empty(n, np.int32), "atten_q15": np.empty(n, np.uint16),
                "manoeuvre": np.empty(n, np.uint8), "flags": np.empty(n, np.uint8)}
        ctype = {np.dtype(np.int16): "int16_t[]", np.dtype(np.int32): "int32_t[]",
                 np.dtype(np.uint32): "uint32_t[]", np.dtype(np.uint16): "uint16_t[]",
                 np.dtype(np.uint8): "uint8_t[]"}
        ptr = lambda a: self.ffi.from_buffer(ctype[a.dtype], a)  # noqa: E731
        self.lib.yf_run_batch(self.state, *(ptr(a) for a in inputs), n,
                              *(ptr(a) for a in outs.values()))
        # widened one at a time, each C array dropped as it goes (a day: 4.3 M samples)
        return FixedTrace(self.params, *(outs.pop(name).astype(np.int64) for name in FIELDS))


def _int16(name: str, values: np.ndarray) -> np.ndarray:
    a = np.asarray(values)
    if a.size and (a.min() < -32768 or a.max() > 32767):
        raise ValueError(f"{name}: values outside int16 [-32768, 32767]")
    return np.ascontiguousarray(a, dtype=np.int16)


def ext_suffix() -> str:
    """The file name ending of this Python's extension modules (ABI and platform)."""
    suffix = sysconfig.get_config_var("EXT_SUFFIX")
    return str(suffix) if suffix else importlib.machinery.EXTENSION_SUFFIXES[0]


def build_tag() -> str:
    """What a build is only good for, part of its cache key: this Python's ABI (its
    extension suffix) and the CPU architecture."""
    return f"{ext_suffix()} {platform.machine()}"


def _load_extension(name: str, built: Path) -> Any:
    """Import a compiled cffi extension once per process."""
    module = sys.modules.get(name)
    if module is None:
        spec = importlib.util.spec_from_file_location(name, built)
        if spec is None or spec.loader is None:
            raise NativeBuildError(f"{built}: not a loadable extension module")
        try:
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
        except ImportError as exc:
            raise NativeBuildError(f"loading {built.name} (in {built.parent}) failed: "
                                   f"{exc}") from exc
        sys.modules[name] = module
    return module


def _compile_extension(root: Path, name: str, cdef: str, source: str, src_dir: Path,
                       c_files: list[str], flags: list[str], what: str) -> Path:
    """The cffi extension `name` under root (compiled from src_dir's c_files on first use,
    in a scratch folder renamed into place, so concurrent builds do not clash). The
    sources are given relative to the scratch folder (cffi compiles in it), and only the
    extension module is kept."""
    try:
        import cffi
    except ImportError as exc:
        raise NativeBuildError(f"building {what} needs cffi: {exc}") from exc

    out_dir = root / name
    built = out_dir / f"{name}{ext_suffix()}"
    if not built.exists():
        tmp = root / f"{name}.tmp{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(src_dir, tmp / "src")
        ffi = cffi.FFI()
        ffi.cdef(cdef)
        ffi.set_source(name, source, sources=[f"src/{c}" for c in c_files],
                       include_dirs=["src"], extra_compile_args=_usable_flags(flags, what))
        try:
            ffi.compile(tmpdir=str(tmp), verbose=False)
        except Exception as exc:  # cffi wraps distutils errors of several kinds
            shutil.rmtree(tmp, ignore_errors=True)
            raise NativeBuildError(f"building {what} failed: {exc}") from exc
        for entry in tmp.iterdir():           # the .c, the objects, the copied sources
            if entry.name != built.name:
                shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
        if not (tmp / built.name).exists():
            shutil.rmtree(tmp, ignore_errors=True)
            raise NativeBuildError(f"building {what}: cffi made no {built.name} in {root}")
        try:
            tmp.rename(out_dir)
        except OSError:  # another process built it first (or a folder of an older build)
            if not built.exists() and out_dir.is_dir():
                os.replace(tmp / built.name, built)
        shutil.rmtree(tmp, ignore_errors=True)
    if not built.exists():
        raise NativeBuildError(f"building {what}: no {built.name} in {out_dir}")
    return built


def build_native(profile: Profile, method: str | None = None,
                 build_dir: str | Path | None = None, strict: bool | None = None
                 ) -> NativeFilter:
    """Compile (or reuse) the cffi extension for the profile's filter and load it (strict:
    warnings are errors; None: as $YAWKIT_NATIVE_STRICT says)."""
    method = method or profile.filter.method
    flags = with_strictness(CFLAGS, strict)
    root = (Path(build_dir) if build_dir else build_root() / "native").resolve()
    scratch = root / "src" / f"{method}-{os.getpid()}"
    src_dir, digest = _generated(profile, method, scratch)
    key = _digest(digest, BATCH_C, CDEF, " ".join(flags), build_tag())
    name = f"_yawfilter_{method}_{key}"
    try:
        built = _compile_extension(root, name, CDEF, BATCH_C, src_dir, ["yaw_filter.c"],
                                   flags, f"the native filter for {method}")
    finally:
        _drop_scratch(scratch)
    return NativeFilter(_load_extension(name, built), profile, method)


def build_driver(profile: Profile, method: str | None = None,
                 build_dir: str | Path | None = None, sanitize: bool = True,
                 variant: str = "fixed", driver: Path | None = None,
                 flags: list[str] | None = None) -> Path:
    """Compile the stand-alone driver (stdin samples -> stdout outputs) of the fixed or
    float core, by default with -fsanitize=undefined,address and no recovery, so any
    undefined behaviour aborts. driver: another main with the same input and output
    (codegen/portable_main.c); flags: instead of CFLAGS and -Werror."""
    method = method or profile.filter.method
    root = (Path(build_dir) if build_dir else build_root() / "native").resolve()
    scratch = root / "src" / f"drv-{variant}-{method}-{os.getpid()}"
    src_dir, digest = _generated(profile, method, scratch, variant)
    driver = driver or (DRIVER_C if variant == "fixed" else FLOAT_DRIVER_C)
    # the fixed core's C files (gyro-odometry's: yaw_filter.c over odo_filter.c, xfloat.c)
    cores = (sorted(p.name for p in src_dir.glob("*.c")) if variant == "fixed"
             else ["yaw_filter_float.c"])
    flags = (list(flags) if flags is not None else CFLAGS + STRICT_FLAGS) + (
        ["-g", "-fsanitize=undefined,address", "-fno-sanitize-recover=all"] if sanitize else [])
    exe = root / (f"driver_{variant}_{method}_"
                  f"{_digest(digest, driver.read_bytes(), ' '.join(flags))}")
    if not exe.exists():
        cc = shutil.which(os.environ.get("CC", "gcc"))
        if cc is None:
            raise NativeBuildError("no C compiler: install gcc (apt-get install gcc)")
        tmp = exe.with_suffix(f".tmp{os.getpid()}")
        cmd = [cc, *flags, "-I", str(src_dir), *(str(src_dir / c) for c in cores), str(driver),
               "-o", str(tmp)] + (["-lm"] if variant == "float" else [])
        result = subprocess.run(cmd, capture_output=True, text=True)
        if result.returncode:
            raise NativeBuildError(f"{' '.join(cmd)}\n{result.stderr}")
        tmp.rename(exe)
    _drop_scratch(scratch)
    return exe


def _drive(exe: Path, gyro_lsb: np.ndarray, d_left: np.ndarray,
           d_right: np.ndarray, temp_lsb: np.ndarray | None = None) -> bytes:
    temps = np.zeros(len(gyro_lsb), dtype=np.int16) if temp_lsb is None else temp_lsb
    samples = np.stack([_int16("gyro_lsb", gyro_lsb), _int16("d_left", d_left),
                        _int16("d_right", d_right), _int16("temp_lsb", temps)],
                       axis=1).astype("<i2")
    result = subprocess.run([str(exe)], input=samples.tobytes(), capture_output=True)
    if result.returncode:
        raise NativeBuildError(f"{exe.name} exited {result.returncode}:\n"
                               + result.stderr.decode(errors="replace")[-4000:])
    return result.stdout


def run_float_driver(exe: Path, gyro_lsb: np.ndarray, d_left: np.ndarray,
                     d_right: np.ndarray, temp_lsb: np.ndarray | None = None
                     ) -> dict[str, np.ndarray]:
    """Feed samples to the float driver; its outputs per field."""
    record = np.dtype([("yaw_deg", "<f4"), ("bias_dps", "<f4"), ("rate_dps", "<f4"),
                       ("atten", "<f4"), ("manoeuvre", "u1"), ("flags", "u1")])
    rows = np.frombuffer(_drive(exe, gyro_lsb, d_left, d_right, temp_lsb), dtype=record)
    return {name: rows[name] for name in record.names or ()}


def run_driver(exe: Path, gyro_lsb: np.ndarray, d_left: np.ndarray,
               d_right: np.ndarray, params=None, temp_lsb: np.ndarray | None = None
               ) -> FixedTrace:
    """Feed samples to the driver; a sanitizer report or crash raises NativeBuildError."""
    stdout = _drive(exe, gyro_lsb, d_left, d_right, temp_lsb)
    record = np.dtype([("yaw_bam", "<u4"), ("bias_q", "<i4"), ("rate_q", "<i4"),
                       ("atten_q15", "<u2"), ("manoeuvre", "u1"), ("flags", "u1")])
    rows = np.frombuffer(stdout, dtype=record)
    return FixedTrace(params, *(rows[name].astype(np.int64) for name in FIELDS))


def run_odo_driver(exe: Path, gyro_lsb: np.ndarray, d_left: np.ndarray,
                   d_right: np.ndarray, temp_lsb: np.ndarray | None = None
                   ) -> dict[str, np.ndarray]:
    """Feed samples to a gyro-odometry driver; every of_output_t field per sample (its
    layout on a little-endian PC: 4 x 32 bits, 2 bytes, 2 of padding)."""
    stdout = _drive(exe, gyro_lsb, d_left, d_right, temp_lsb)
    record = np.dtype([("yaw_bam", "<u4"), ("bias_q", "<i4"), ("rate_q", "<i4"),
                       ("yaw_sd_q16", "<u4"), ("manoeuvre", "u1"), ("flags", "u1"),
                       ("pad", "<u2")])
    rows = np.frombuffer(stdout, dtype=record)
    return {name: rows[name].astype(np.int64) for name in record.names or ()
            if name != "pad"}


# ------------------------------------------------------------------ host execution
# The filters the host tools run (yawkit evaluate, report: host/compare/methods.py), compiled:
# the fixed model through the generated C above, the float reference (host/spec/reference.py,
# host/spec/zaru.py) and two peers' loops (host/compare/peers.py) through a C double build
# of the same operations in the same order (templates/reference_double.c.j2). Both are
# bit-identical to the Python (tests/test_compiled_reference.py), which stays the
# specification. Each function returns None where the compiled code cannot promise that
# (inputs outside the range it is exact for, or a sample where the Python raises): the
# caller then runs the Python.

def _x86() -> bool:
    import platform

    return platform.machine().lower() in ("x86_64", "amd64", "i386", "i486", "i586", "i686",
                                          "x86")


# IEEE double arithmetic as Python's: no contraction into FMA, no fast-math, SSE2 instead
# of x87's extended precision on x86 (-fexcess-precision=standard for any other target
# with excess precision).
DOUBLE_CFLAGS = (["-std=c99", "-O2", "-Wall", "-Wextra", "-Wconversion",
                  "-ffp-contract=off", "-fno-fast-math", "-fexcess-precision=standard",
                  "-frounding-math"]
                 + (["-msse2", "-mfpmath=sse"] if _x86() else []))
# Of these, the two a compiler may not know are dropped (with a warning) when it rejects
# them: neither changes a result here (x86 computes in SSE2 and the other targets have no
# excess precision; the Python never leaves round-to-nearest). The others are needed for
# bit-exactness: a compiler without them fails the build, and the Python runs.
OPTIONAL_FLAGS = ("-fexcess-precision=standard", "-frounding-math")
REFERENCE_TEMPLATE = "reference_double.c"
RING_MAX = 64          # filter.window_blocks <= 64 (profile check): 63 completed blocks

REFERENCE_TYPES = """
typedef struct {
    int64_t gyro_sign, left_sign, right_sign, max_ticks, n_stop, n_straight, mismatch_q16,
            block_samples, blocks, calib_samples;
} rd_front_t;
typedef struct {
    int64_t method, thermal, reset_samples, stop_max_samples;
    double period_s, sens, i_c, theta, c1, c2, temp_min_lsb, slope_max;
} rd_reference_t;
typedef struct {
    int64_t use_temp, block, lookahead, settle_samples, settle_spin_samples, halt_samples,
            gate_max_rejects;
    double period_s, sens, sens_sq, temp_alpha, noise_alpha, q_bias, q_slope, gate2,
           straight_var, p00_0, p11_0, noise_var0;
} rd_zaru_t;
"""
REFERENCE_FUNCS = """
int64_t rd_reference(const rd_front_t *fp, const rd_reference_t *p, const int64_t *gyro,
                     const int64_t *d_left, const int64_t *d_right, const int64_t *temp,
                     size_t n, double *out_rate, double *out_bias, double *out_atten,
                     int8_t *out_manoeuvre, double *out_yaw, uint8_t *out_flags,
                     double *out_eps0);
int64_t rd_zaru(const rd_front_t *fp, const rd_zaru_t *p, const int64_t *gyro,
                const int64_t *d_left, const int64_t *d_right, const int64_t *temp, size_t n,
                double *out_rate, double *out_bias, double *out_bias_sd,
                int8_t *out_manoeuvre, double *out_yaw, uint8_t *out_flags, double *out_eps0);
void rd_ros_ema(const double *rate, const uint8_t *still, size_t start, size_t n,
                double alpha, double *out);
int64_t rd_kalman(const double *u_in, const double *z_in, const double *r_in, size_t start,
                  size_t n, double period_s, double q_yaw, double q_bias, double p11_0,
                  double *out_yaw, double *out_bias, double *out_var);
void rd_unwrapped_error(const double *yaw, const double *truth, size_t n, double *out);
void rd_wrap_deg(const double *a, size_t n, double *out);
"""
REFERENCE_METHODS = {"raw": 0, "hdr": 1, "ehdr": 2, "augmented": 3}
# The C is exact for integer inputs below this in magnitude (gyro, temperature): every
# integer it forms stays far within int64 and converts to double exactly.
EXACT_INPUT_LIMIT = 1 << 31


def reference_source() -> str:
    """reference_double.c, rendered with the spec's constants."""
    from yawkit.host.spec import manoeuvre as mv
    from yawkit.host.spec import zaru

    from .generate import render

    return render(REFERENCE_TEMPLATE, {
        "STOP": mv.STOP, "STRAIGHT": mv.STRAIGHT, "CURVE": mv.CURVE,
        "FLAG_CALIBRATING": mv.FLAG_CALIBRATING, "FLAG_RESET": mv.FLAG_RESET,
        "FLAG_ENC_RANGE": mv.FLAG_ENC_RANGE, "FLAG_FUSED": zaru.FLAG_FUSED,
        "FLAG_REJECTED": zaru.FLAG_REJECTED, "FLAG_HALTED": zaru.FLAG_HALTED,
        "RING_MAX": RING_MAX, "CDEF": REFERENCE_TYPES.strip()})


_loaded: dict[tuple[str, str], Any] = {}      # (flags, build root) -> extension module
_failed: dict[tuple[str, str], NativeBuildError] = {}     # the same -> its build's error


def build_reference(build_dir: str | Path | None = None, strict: bool | None = None) -> Any:
    """The compiled float reference (a cffi extension module), built once into the build
    folder's native/ (under a hash of its source and flags) and loaded once per process
    (strict: warnings are errors; None: as $YAWKIT_NATIVE_STRICT says)."""
    root = (Path(build_dir) if build_dir else build_root() / "native").resolve()
    flags = with_strictness(DOUBLE_CFLAGS, strict)
    key = (" ".join(flags), str(root))
    if key in _loaded:
        return _loaded[key]
    if key in _failed:
        raise _failed[key]
    source = reference_source()
    cdef = REFERENCE_TYPES + REFERENCE_FUNCS
    name = f"_yawref_{_digest(source, cdef, ' '.join(flags), build_tag())}"
    scratch = root / "src" / f"reference-{os.getpid()}"
    try:
        if not (root / name).exists():
            scratch.mkdir(parents=True, exist_ok=True)
            (scratch / "reference_double.c").write_text(source)
        built = _compile_extension(root, name, cdef,
                                   "#include <stdint.h>\n#include <stddef.h>\n" + cdef,
                                   scratch, ["reference_double.c"], flags,
                                   "the compiled float reference")
        module = _load_extension(name, built)
    except NativeBuildError as exc:
        _failed[key] = _with_hint(exc)
        raise _failed[key] from exc
    except OSError as exc:          # the build folder cannot be written
        _failed[key] = _with_hint(f"building the compiled float reference in {root}: {exc}")
        raise _failed[key] from exc
    finally:
        _drop_scratch(scratch)
    _loaded[key] = module
    return module


def exact_inputs(gyro: np.ndarray, d_left: np.ndarray, d_right: np.ndarray,
                 temp: np.ndarray | None) -> tuple[np.ndarray, ...] | None:
    """The filter inputs as contiguous int64 arrays (temp None: zeros, as the Python's),
    or None when the compiled filters are not exact for them (not integers; a gyro or
    temperature reading beyond +-2^31)."""
    out = []
    for name, a in (("gyro", gyro), ("d_left", d_left), ("d_right", d_right),
                    ("temp", temp)):
        if a is None:
            out.append(np.zeros(len(gyro), dtype=np.int64))
            continue
        a = np.asarray(a)
        if a.dtype.kind not in "iu":
            return None
        if a.dtype.kind == "u" and a.size and int(a.max()) >= 1 << 63:
            return None
        a = np.ascontiguousarray(a, dtype=np.int64)
        if name in ("gyro", "temp") and a.size and (int(a.min()) <= -EXACT_INPUT_LIMIT
                                                    or int(a.max()) >= EXACT_INPUT_LIMIT):
            return None
        out.append(a)
    return tuple(out)


def _front_params(ffi: Any, profile: Profile) -> Any:
    from yawkit.host.spec import manoeuvre as mv

    front = mv.Front(profile)
    return ffi.new("rd_front_t *", {
        "gyro_sign": front.gyro_sign, "left_sign": front.left_sign,
        "right_sign": front.right_sign, "max_ticks": front.max_ticks,
        "n_stop": front.n_stop, "n_straight": front.n_straight,
        "mismatch_q16": front.mismatch_q16, "block_samples": front.window.block_samples,
        "blocks": front.window.blocks, "calib_samples": profile.filter.calib_samples})


def _buffers(ffi: Any, n: int, kinds: str) -> tuple[list[np.ndarray], list[Any]]:
    """Output arrays of the kinds ('d' double, 'b' int8, 'B' uint8) and their pointers."""
    dtypes = {"d": (np.float64, "double[]"), "b": (np.int8, "int8_t[]"),
              "B": (np.uint8, "uint8_t[]")}
    arrays = [np.empty(n, dtype=dtypes[k][0]) for k in kinds]
    return arrays, [ffi.from_buffer(dtypes[k][1], a, require_writable=True)
                    for k, a in zip(kinds, arrays)]


def _input_ptrs(ffi: Any, inputs: tuple[np.ndarray, ...]) -> list[Any]:
    return [ffi.from_buffer("int64_t[]", a) for a in inputs]


def reference_trace(profile: Profile, method: str | None, inputs: tuple[np.ndarray, ...],
                    build_dir: str | Path | None = None) -> Any:
    """host/spec/reference.py's Trace of the inputs (exact_inputs) from power-on, compiled;
    None where the Python raises (it should then be run to raise)."""
    from yawkit.host.spec import reference

    ref = reference.ReferenceFilter(profile, method)     # checks the method; its numbers
    mod = build_reference(build_dir)
    ffi, lib = mod.ffi, mod.lib
    params = ffi.new("rd_reference_t *", {
        "method": REFERENCE_METHODS[ref.method], "thermal": int(ref.thermal),
        "reset_samples": profile.filter.reset_samples,
        "stop_max_samples": profile.filter.stop_mean_max_samples,
        "period_s": ref.period_s, "sens": ref.sens_lsb_per_dps, "i_c": ref.i_c_dps,
        "theta": ref.theta_dps, "c1": ref.c1, "c2": ref.c2,
        "temp_min_lsb": ref.temp_min_lsb, "slope_max": ref.slope_max})
    n = len(inputs[0])
    arrays, ptrs = _buffers(ffi, n, "dddbdBd")
    rc = lib.rd_reference(_front_params(ffi, profile), params, *_input_ptrs(ffi, inputs), n,
                          *ptrs)
    if rc != -1:
        return None
    rate, bias, atten, manoeuvre, yaw, flags, eps0 = arrays
    return reference.Trace(ref.method, rate, bias, atten, manoeuvre, yaw, flags,
                           np.divide(eps0, ref.sens_lsb_per_dps, out=eps0))


def zaru_trace(profile: Profile, inputs: tuple[np.ndarray, ...], has_temp: bool,
               build_dir: str | Path | None = None) -> Any:
    """host/spec/zaru.py's ZaruTrace of the inputs from power-on, compiled; None where the
    Python raises."""
    from yawkit.host.spec import zaru

    z = zaru.ZaruFilter(profile, has_temp=has_temp)     # its numbers and power-on state
    f = profile.filter
    mod = build_reference(build_dir)
    ffi, lib = mod.ffi, mod.lib
    params = ffi.new("rd_zaru_t *", {
        "use_temp": int(z.use_temp), "block": z.block, "lookahead": z.lookahead,
        "settle_samples": f.zaru_settle_samples,
        "settle_spin_samples": f.zaru_settle_spin_samples,
        "halt_samples": f.zaru_halt_samples, "gate_max_rejects": f.zaru_gate_max_rejects,
        "period_s": z.period_s, "sens": z.sens, "sens_sq": z.sens ** 2,
        "temp_alpha": z.temp_alpha, "noise_alpha": z.noise_alpha, "q_bias": z.q_bias,
        "q_slope": z.q_slope, "gate2": z.gate2, "straight_var": z.straight_var,
        "p00_0": z.p00, "p11_0": z.p11, "noise_var0": z.noise_var})
    if z.settle_needed != f.zaru_settle_samples or z.quiet or z.rejects or z.p01 or z.b \
            or z.k or z.u or z.u_ref or z.u_started:
        raise AssertionError("zaru.ZaruFilter's power-on state is not the C's")
    n = len(inputs[0])
    arrays, ptrs = _buffers(ffi, n, "dddbdBd")
    rc = lib.rd_zaru(_front_params(ffi, profile), params, *_input_ptrs(ffi, inputs), n, *ptrs)
    if rc != -1:
        return None
    rate, bias, bias_sd, manoeuvre, yaw, flags, eps0 = arrays
    return zaru.ZaruTrace(rate, bias, bias_sd, manoeuvre, yaw, flags,
                          np.divide(eps0, z.sens, out=eps0))


def ros_ema_drift(rate_dps: np.ndarray, still: np.ndarray, start: int, alpha: float,
                  build_dir: str | Path | None = None) -> np.ndarray:
    """peers.wheel_stationary_ema's recurrence, compiled: the drift per sample (0 before
    start)."""
    mod = build_reference(build_dir)
    ffi = mod.ffi
    rate = np.ascontiguousarray(rate_dps, dtype=np.float64)
    flags = np.ascontiguousarray(still, dtype=np.uint8)
    out = np.zeros(len(rate))
    mod.lib.rd_ros_ema(ffi.from_buffer("double[]", rate), ffi.from_buffer("uint8_t[]", flags),
                       min(start, len(rate)), len(rate), float(alpha),
                       ffi.from_buffer("double[]", out, require_writable=True))
    return out


def kalman_loop(u: np.ndarray, z: np.ndarray, r: np.ndarray, start: int, period_s: float,
                q_yaw: float, q_bias: float, p11_0: float,
                build_dir: str | Path | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """peers.kalman_gyro_encoder's loop, compiled: (yaw, bias, bias variance) per sample
    (0, 0, p11_0 before start); None where the Python divides by zero."""
    mod = build_reference(build_dir)
    ffi = mod.ffi
    n = len(u)
    ins = [np.ascontiguousarray(a, dtype=np.float64) for a in (u, z, r)]
    yaw, bias, var = np.zeros(n), np.zeros(n), np.full(n, p11_0)
    rc = mod.lib.rd_kalman(*(ffi.from_buffer("double[]", a) for a in ins), min(start, n), n,
                           float(period_s), float(q_yaw), float(q_bias), float(p11_0),
                           *(ffi.from_buffer("double[]", a, require_writable=True)
                             for a in (yaw, bias, var)))
    return None if rc != -1 else (yaw, bias, var)


def unwrapped_error(yaw_deg: np.ndarray, truth_deg: np.ndarray,
                    build_dir: str | Path | None = None) -> np.ndarray:
    """evaluate.score's accumulated error, compiled: np.degrees(np.unwrap(np.radians(
    wrap_deg(yaw - truth)))) bit for bit."""
    mod = build_reference(build_dir)
    ffi = mod.ffi
    yaw = np.ascontiguousarray(yaw_deg, dtype=np.float64)
    truth = np.ascontiguousarray(truth_deg, dtype=np.float64)
    if yaw.shape != truth.shape or yaw.ndim != 1:
        raise ValueError(f"yaw {yaw.shape} and truth {truth.shape}: one value per sample")
    out = np.empty(len(yaw))
    mod.lib.rd_unwrapped_error(ffi.from_buffer("double[]", yaw), ffi.from_buffer("double[]", truth),
                               len(yaw), ffi.from_buffer("double[]", out, require_writable=True))
    return out


def wrap_deg(angle_deg: np.ndarray, build_dir: str | Path | None = None) -> np.ndarray:
    """estimate.wrap_deg of a 1-d float array, compiled (the same values; a NaN may differ
    in its sign bit)."""
    mod = build_reference(build_dir)
    ffi = mod.ffi
    a = np.ascontiguousarray(angle_deg, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"wrap_deg: a 1-d array, not {a.shape}")
    out = np.empty(len(a))
    mod.lib.rd_wrap_deg(ffi.from_buffer("double[]", a), len(a),
                        ffi.from_buffer("double[]", out, require_writable=True))
    return out


_natives: dict[tuple[str, str, str], NativeFilter] = {}


def fixed_trace(profile: Profile, method: str | None, inputs: tuple[np.ndarray, ...],
                has_temp: bool = True, build_dir: str | Path | None = None
                ) -> FixedTrace | None:
    """host/spec/fixed.py's FixedTrace of the inputs from power-on, through the generated C
    (build_native, cached per profile and method); None where the C's int16 interface
    cannot take them (a gyro or temperature reading beyond int16; zaru on a log without
    temperature, whose regressor the generated C does not switch). Increments beyond int16
    are limited to it first: the filter limits them to max_ticks_per_sample (<= 127) anyway."""
    method = method or profile.filter.method
    if method == "zaru" and not has_temp:
        return None
    gyro, d_left, d_right, temp = inputs
    for a in (gyro, temp):
        if a.size and (int(a.min()) < -32768 or int(a.max()) > 32767):
            return None
    key = (profile.to_toml(), method, str(build_dir))
    native = _natives.get(key)
    if native is None:
        try:
            native = _natives[key] = build_native(profile, method, build_dir)
        except NativeBuildError as exc:
            raise _with_hint(exc) from exc
        except OSError as exc:      # the build folder cannot be written
            raise _with_hint(f"building the native filter for {method}: {exc}") from exc
    native.reset()
    return native.run_int16(*(a.astype(np.int16) for a in (gyro, _limit16(d_left),
                                                           _limit16(d_right), temp)))


def _limit16(a: np.ndarray) -> np.ndarray:
    """a within int16 (a copy only when it is not)."""
    if a.size and (int(a.min()) < -32768 or int(a.max()) > 32767):
        return np.clip(a, -32768, 32767)
    return a


# ------------------------------------------------------------------ xfloat and gyro-odometry
XF_CDEF = """
typedef struct { int32_t m; int16_t e; } xf_t;
xf_t xf_from_i64(int64_t v);
xf_t xf_neg(xf_t a);
xf_t xf_abs(xf_t a);
xf_t xf_add(xf_t a, xf_t b);
xf_t xf_sub(xf_t a, xf_t b);
xf_t xf_mul(xf_t a, xf_t b);
xf_t xf_div(xf_t a, xf_t b);
xf_t xf_sqrt(xf_t a);
int8_t xf_cmp(xf_t a, xf_t b);
xf_t xf_soft(xf_t x, xf_t threshold);
int64_t xf_to_fixed(xf_t a, int16_t frac_bits, int64_t limit);
"""


def _build_module(stem: str, write: Any, cdef: str, source: str, c_files: list[str],
                  build_dir: str | Path | None, strict: bool | None, what: str) -> Any:
    """A cffi extension of generated sources (write(folder) writes them), cached under a
    hash of the sources, cdef and flags as build_native's."""
    flags = with_strictness(CFLAGS, strict)
    root = (Path(build_dir) if build_dir else build_root() / "native").resolve()
    scratch = root / "src" / f"{stem}-{os.getpid()}"
    try:
        paths = write(scratch)
        digest = _digest(*(p.read_bytes() for p in paths))
        name = f"_yaw{stem}_{_digest(digest, source, cdef, ' '.join(flags), build_tag())}"
        built = _compile_extension(root, name, cdef, source, scratch, c_files, flags, what)
    finally:
        _drop_scratch(scratch)
    return _load_extension(name, built)


def build_xfloat(build_dir: str | Path | None = None, strict: bool | None = None) -> Any:
    """xfloat.c alone as a cffi extension (its tests: every operation against
    host/spec/xfloat.py)."""
    from .generate import write_xfloat_sources

    return _build_module("xfloat", write_xfloat_sources, XF_CDEF, '#include "xfloat.h"\n',
                         ["xfloat.c"], build_dir, strict, "the xfloat operations")


ODO_FUNCS = """
void of_init(of_state_t *state);
void of_step(of_state_t *state, int16_t gyro_lsb, int16_t d_left_ticks,
             int16_t d_right_ticks, int16_t temp_lsb, of_output_t *out);
void of_reset_yaw(of_state_t *state);
void of_recalibrate(of_state_t *state);
void of_run_batch(of_state_t *state, const int16_t *gyro, const int16_t *d_left,
                  const int16_t *d_right, const int16_t *temp, size_t n, uint32_t *yaw_bam,
                  int32_t *bias_q, int32_t *rate_q, uint32_t *yaw_sd_q16, uint8_t *manoeuvre,
                  uint8_t *flags);
"""

def odo_cdef(profile: Profile, has_temp: bool = True) -> str:
    """The types of odo_filter.h (and xf_t) for cffi, taken from the generated header with
    its array sizes as numbers, so that the tests read every field of the C state."""
    from .context import odo_context, xfloat_context
    from .generate import render

    context = odo_context(profile, has_temp)
    sizes = {"OF_N_STATES": context["n_states"], "OF_P_SIZE": context["p_size"],
             "OF_SPLIT_WINDOW": context["split_window"]}
    types = []
    for header in (render("xfloat.h", xfloat_context()), render("odo_filter.h", context)):
        text = re.sub(r"/\*.*?\*/", "", header, flags=re.S)
        types += re.findall(r"typedef struct \{.*?\} \w+;", text, flags=re.S)
    cdef = "\n".join(types)
    for name, value in sizes.items():
        cdef = cdef.replace(f"[{name}]", f"[{value}]")
    return cdef + "\n"


ODO_BATCH_C = """
#include <stddef.h>
#include "odo_filter.h"
void of_run_batch(of_state_t *state, const int16_t *gyro, const int16_t *d_left,
                  const int16_t *d_right, const int16_t *temp, size_t n, uint32_t *yaw_bam,
                  int32_t *bias_q, int32_t *rate_q, uint32_t *yaw_sd_q16, uint8_t *manoeuvre,
                  uint8_t *flags)
{
    of_output_t out;
    for (size_t i = 0; i < n; i++) {
        of_step(state, gyro[i], d_left[i], d_right[i], temp[i], &out);
        yaw_bam[i] = out.yaw_bam;
        bias_q[i] = out.bias_q;
        rate_q[i] = out.rate_q;
        yaw_sd_q16[i] = out.yaw_sd_q16;
        manoeuvre[i] = out.manoeuvre;
        flags[i] = out.flags;
    }
}
"""
ODO_OUTPUTS = (("yaw_bam", np.uint32, "uint32_t[]"), ("bias_q", np.int32, "int32_t[]"),
               ("rate_q", np.int32, "int32_t[]"), ("yaw_sd_q16", np.uint32, "uint32_t[]"),
               ("manoeuvre", np.uint8, "uint8_t[]"), ("flags", np.uint8, "uint8_t[]"))


@dataclass
class NativeOdoFilter:
    """gyro-odometry's generated C core behind the API of
    yawkit.host.spec.gyro_odometry_fixed.GyroOdometryFixedFilter."""
    module: Any               # the cffi extension module (ffi, lib)

    def __post_init__(self) -> None:
        self.ffi = self.module.ffi
        self.lib = self.module.lib
        self.state = self.ffi.new("of_state_t *")
        self.out = self.ffi.new("of_output_t *")
        self.reset()

    @property
    def state_size(self) -> int:
        return int(self.ffi.sizeof("of_state_t"))

    def reset(self) -> None:
        self.lib.of_init(self.state)

    def reset_yaw(self) -> None:
        self.lib.of_reset_yaw(self.state)

    def recalibrate(self) -> None:
        self.lib.of_recalibrate(self.state)

    def step(self, gyro_lsb: int, d_left_ticks: int, d_right_ticks: int,
             temp_lsb: int = 0) -> Any:
        """One step; an OdoStep (host/spec/gyro_odometry_fixed.py) of every output field."""
        from yawkit.host.spec.gyro_odometry_fixed import OdoStep

        self.lib.of_step(self.state, gyro_lsb, d_left_ticks, d_right_ticks, temp_lsb, self.out)
        o = self.out
        return OdoStep(o.yaw_bam, o.bias_q, o.rate_q, o.yaw_sd_q16, o.manoeuvre, o.flags)

    def run_arrays(self, gyro_lsb: np.ndarray, d_left: np.ndarray, d_right: np.ndarray,
                   temp_lsb: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Every output field per sample from the current state (inputs must fit int16)."""
        temps = np.zeros(len(gyro_lsb), dtype=np.int16) if temp_lsb is None else temp_lsb
        inputs = [_int16(name, a) for name, a in (("gyro_lsb", gyro_lsb), ("d_left", d_left),
                                                   ("d_right", d_right), ("temp_lsb", temps))]
        n = len(inputs[0])
        outs = {name: np.empty(n, dtype) for name, dtype, _ in ODO_OUTPUTS}
        ctypes = {name: ctype for name, _, ctype in ODO_OUTPUTS}
        self.lib.of_run_batch(self.state,
                              *(self.ffi.from_buffer("int16_t[]", a) for a in inputs), n,
                              *(self.ffi.from_buffer(ctypes[k], a) for k, a in outs.items()))
        return outs


def build_odo(profile: Profile, has_temp: bool = True, build_dir: str | Path | None = None,
              strict: bool | None = None) -> NativeOdoFilter:
    """gyro-odometry's C core (odo_filter.c with xfloat.c) for the profile as a cffi
    extension, cached as build_native's; a fresh filter on it."""
    from .generate import write_odo_sources

    module = _build_module("odo", lambda folder: write_odo_sources(profile, folder, has_temp),
                           odo_cdef(profile, has_temp) + ODO_FUNCS, ODO_BATCH_C, ["odo_filter.c", "xfloat.c"], build_dir,
                           strict, "the gyro-odometry core")
    return NativeOdoFilter(module)

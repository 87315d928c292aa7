"""gyro-odometry's core on the AVR (codegen/bench/odo.py): the bench firmware steps
of_step on an ATmega328P in simavr and sends every step's output and the final state; the
outputs must be bit-identical to the fixed model (8-bit MCU, 16-bit int: the C's integer
promotions differ from the PC's, and xfloat's AVR paths differ from the PC's), with the
temperature and the time regressor. Cycles are reported, not asserted here: the figures
and the issue's targets are in the gyro-odometry section of docs/fixed_point.md."""
from __future__ import annotations

import random
import shutil
import subprocess

import numpy as np
import pytest

from yawkit.codegen import bench
from yawkit.codegen.bench.odo import odo_bench_sequence, run_odo_bench
from yawkit.codegen.build import LDFLAGS, MCU, compiler_flags
from yawkit.codegen.core_size import odo_core_size
from yawkit.codegen.generate import write_xfloat_sources
from yawkit.host.spec import gyro_odometry as go
from yawkit.host.spec import gyro_odometry_fixed as gf
from yawkit.host.spec import profile as profile_mod
from yawkit.host.spec import xfloat as xf
from yawkit.host.spec.fixed_format import ODO_STAGES
from yawkit.host.spec.xfloat import XF


def _tools_missing() -> str | None:
    for tool in ("avr-gcc", "avr-size", "avr-nm", "gcc"):
        if shutil.which(tool) is None:
            return f"{tool} not installed"
    try:
        bench.simavr_include_dir()
    except Exception as exc:  # VirtualKitError: no simavr headers
        return str(exc)
    return None


pytestmark = pytest.mark.skipif(_tools_missing() is not None, reason=str(_tools_missing()))


@pytest.mark.parametrize("has_temp", [True, False], ids=["temp", "time"])
def test_the_avr_computes_the_models_bits(profile, has_temp):
    """Every output of every step on the AVR equals the model's (run_odo_bench raises at
    the first that differs), and the final state is the model's state's size; the
    sequence reaches the paths it is built for, and every stage runs."""
    inputs = odo_bench_sequence(profile, has_temp)
    result = run_odo_bench(profile, has_temp, inputs)
    assert len(result.cycles) == len(inputs) and result.cycles.min() > 0
    assert len(result.state_bytes) == result.state_size
    flags = result.outputs["flags"].astype(int)
    for bit in (go.FLAG_FUSED, go.FLAG_REJECTED, go.FLAG_HALTED, go.FLAG_ROTATING,
                go.FLAG_GUARDED):
        assert np.any(flags & bit), hex(bit)
    assert set(range(ODO_STAGES + 1)) <= set(result.stages.tolist())
    # the model agrees on what ran: its final yaw is the AVR's last output's
    model = gf.GyroOdometryFixedFilter(profile, has_temp)
    last = model.run_arrays(inputs.gyro, inputs.d_left, inputs.d_right, inputs.temp)
    assert last["yaw_bam"][-1] == int(result.outputs["yaw_bam"][-1])


def test_a_wrong_core_is_caught(profile):
    """The check can fail: inputs the model is then stepped on differently (one sample's
    gyro changed after the AVR ran) are refused."""
    inputs = odo_bench_sequence(profile, True)
    result = run_odo_bench(profile, True, inputs)
    gyro = inputs.gyro.copy()
    gyro[500] = np.int16(gyro[500] + 1000)
    tampered = bench.BenchInput(gyro, inputs.d_left, inputs.d_right, "tampered", inputs.temp)
    with pytest.raises(bench.BenchError):
        from yawkit.codegen.bench import odo

        odo._check_against_model(profile, True, tampered, result.outputs)


def test_core_size_is_measured(profile):
    size = odo_core_size(profile)
    assert size.flash_bytes > 0 and size.state_bytes > 0
    assert size.method == "gyro-odometry"


# ------------------------------------------------------------------ xfloat on the AVR

# A bench of the xfloat operations: each operand pair of the table through the operation
# it names, the result's 6 bytes sent on the UART (the harness records them); the AVR's
# own paths of xfloat.c (its assembly) against host/spec/xfloat.py.
XF_BENCH_C = r"""
#include <stdint.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/pgmspace.h>
#include <avr/sleep.h>
#include <string.h>
#include "xfloat.h"
#include "ops.h"

static void put(uint8_t b)
{
    while (!(UCSR0A & _BV(UDRE0))) {
    }
    UDR0 = b;
}

int main(void)
{
    uint16_t i;
    uint8_t k;
    cli();
    UCSR0A = (uint8_t)_BV(U2X0);
    UBRR0H = 0u;
    UBRR0L = 0u;
    UCSR0C = (uint8_t)(_BV(UCSZ01) | _BV(UCSZ00));
    UCSR0B = (uint8_t)_BV(TXEN0);
    GPIOR0 = 1u;
    GPIOR0 = 2u;
    for (i = 0u; i < N_OPS; i++) {
        xf_t a, b, r;
        int64_t v;
        uint8_t op = pgm_read_byte(&ops[i].op);
        memcpy_P(&a, &ops[i].a, sizeof a);
        memcpy_P(&b, &ops[i].b, sizeof b);
        memcpy_P(&v, &ops[i].v, sizeof v);
        r = a;
        switch (op) {
        case 0: xfp_add(&r, &a, &b); break;
        case 1: xfp_sub(&r, &a, &b); break;
        case 2: xfp_mul(&r, &a, &b); break;
        case 3: xfp_mac(&r, &a, &b); break;
        case 4: xfp_msub(&r, &a, &b); break;
        case 5: xfp_div(&r, &a, &b); break;
        case 6: xfp_sqrt(&r, &a); break;
        case 7: xfp_from_i64p(&r, &v); break;
        case 8: xfp_from_i32(&r, (int32_t)v); break;
        default: v = xfp_to_fixed(&a, b.e, (int64_t)1 << 62); memcpy(&r, &v, sizeof r); break;
        }
        for (k = 0u; k < sizeof r; k++) {
            put(((const uint8_t *)&r)[k]);
        }
    }
    UCSR0A = (uint8_t)(UCSR0A | _BV(TXC0));
    while (!(UCSR0A & _BV(TXC0))) {
    }
    GPIOR0 = 3u;
    sleep_cpu();
    for (;;) {
    }
}
"""
XF_OPS = 10


def _xf_operands(rng: random.Random, n: int) -> list[tuple[int, XF, XF, int]]:
    """(op, a, b, v) rows: mantissas at their extremes and ties now and then, exponents
    near each other (alignment, cancellation) or at the range's ends (flush, saturation)."""
    specials = [xf.M_MIN, xf.M_MAX, xf.M_MIN + 1, xf.M_MAX - 1, 3 << 29, (3 << 29) + 1]

    def value() -> XF:
        if rng.random() < 0.05:
            return xf.ZERO
        m = rng.choice(specials) if rng.random() < 0.3 else rng.randint(xf.M_MIN, xf.M_MAX)
        e = (rng.choice([xf.EMIN, xf.EMIN + 1, xf.EMIN + 30, xf.EMAX, xf.EMAX - 1, xf.EMAX - 30])
             if rng.random() < 0.1 else rng.randint(-60, 10))
        return XF(-m if rng.random() < 0.5 else m, e)

    rows = []
    for op in range(XF_OPS):
        for _ in range(n):
            a, b = value(), value()
            if op <= 1 and rng.random() < 0.5 and a.m and b.m:
                b = XF(b.m, max(xf.EMIN, min(xf.EMAX, a.e + rng.randint(-33, 33))))
                if rng.random() < 0.3:
                    b = XF(-a.m if op == 0 else a.m, a.e)          # cancellation to zero
            if op == 6 and rng.random() < 0.9:
                a = xf.absolute(a)
            if op == 9:
                b = XF(0, rng.randint(-70, 70))                     # frac_bits
            v = rng.choice([rng.randint(-(1 << 63) + 1, (1 << 63) - 1), rng.randint(-9, 9),
                            rng.randint(-(1 << 31), (1 << 31) - 1), -(1 << 31), (1 << 31) - 1,
                            (1 << 40) + 1, -(1 << 47)])
            if op == 8:
                v = max(-(1 << 31), min((1 << 31) - 1, v))
            rows.append((op, a, b, v))
    return rows


def _xf_expected(op: int, a: XF, b: XF, v: int) -> bytes:
    funcs = {0: lambda: xf.add(a, b), 1: lambda: xf.sub(a, b), 2: lambda: xf.mul(a, b),
             3: lambda: xf.add(a, xf.mul(a, b)), 4: lambda: xf.sub(a, xf.mul(a, b)),
             5: lambda: xf.div(a, b), 6: lambda: xf.sqrt(a), 7: lambda: xf.from_int(v),
             8: lambda: xf.from_int(v)}
    if op in funcs:
        r = funcs[op]()
        return r.m.to_bytes(4, "little", signed=True) + r.e.to_bytes(2, "little", signed=True)
    fixed = xf.to_fixed(a, b.e, 1 << 62)
    return fixed.to_bytes(8, "little", signed=True)[:6]


def test_xfloat_on_the_avr_computes_the_models_bits(tmp_path):
    """xfloat.c's AVR paths (the assembly sums, products, square root; the conversions)
    give host/spec/xfloat.py's bits on random operands, their extremes, ties,
    cancellations and the exponent range's ends."""
    rows = _xf_operands(random.Random(5), 100)
    write_xfloat_sources(tmp_path)
    table = ["typedef struct { uint8_t op; xf_t a; xf_t b; int64_t v; } op_t;",
             f"#define N_OPS {len(rows)}u", "static const op_t ops[N_OPS] PROGMEM = {"]
    table += [f"{{{op}, {{{a.m}, {a.e}}}, {{{b.m}, {b.e}}}, INT64_C({v})}},"
              for op, a, b, v in rows]
    (tmp_path / "ops.h").write_text("\n".join(table) + "\n};\n")
    (tmp_path / "xf_bench.c").write_text(XF_BENCH_C)
    objs = []
    for src in ("xfloat.c", "xf_bench.c"):
        obj = tmp_path / (src[:-2] + ".o")
        subprocess.run(["avr-gcc", *compiler_flags(profile_mod.default()), f"-I{tmp_path}", "-c",
                        str(tmp_path / src), "-o", str(obj)], check=True)
        objs.append(str(obj))
    elf = tmp_path / "xf_bench.elf"
    subprocess.run(["avr-gcc", f"-mmcu={MCU}", "-Os", *LDFLAGS, *objs, "-o", str(elf)],
                   check=True)
    uart = tmp_path / "uart.bin"
    subprocess.run([str(bench.build_harness()), str(elf), "--cycles-out",
                    str(tmp_path / "c.bin"), "--uart-out", str(uart), "--result",
                    str(tmp_path / "r.json")], check=True, capture_output=True)
    got = uart.read_bytes()
    assert len(got) == 6 * len(rows)
    bad = [(op, a, b, v) for k, (op, a, b, v) in enumerate(rows)
           if got[6 * k:6 * k + 6] != _xf_expected(op, a, b, v)]
    assert not bad, bad[:5]



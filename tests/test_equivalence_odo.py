"""gyro-odometry's generated C core (odo_filter.c, native through cffi) against its integer
model host/spec/gyro_odometry_fixed.py, bit for bit: every output field after every step,
and where the tests go step by step, every field of the C state (of_state_t, read through
the types cffi takes from the generated header) after every step and every command.

The step-by-step scenario is built to reach every path of the core (each test checks that
it did): calibration, rest blocks held and fused, the integrator halted and its escrow
released by motion and by a hand turn (a rotation without wheels), spins and the rocking
noise, a slip burst rejected by the gate, the guard on and off again, the regressor's
re-centring, saturated gyro and encoder readings, temperature at both ends of int16, and
the commands at every stage of the pipeline. Profiles whose C differs: the temperature or
the time regressor, blocks of 4 samples (a block's last stage and the next block's first
on one tick) and of 64 (the widest sums), another full scale with the chip and an encoder
turned round and a one-block manoeuvre window.
"""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from yawkit.codegen.native import NativeOdoFilter, build_odo
from yawkit.host.sim.simulate import SCENARIOS, simulate
from yawkit.host.spec import gyro_odometry as go
from yawkit.host.spec import gyro_odometry_fixed as gf
from yawkit.host.spec import manoeuvre as mv
from yawkit.host.spec import profile as profile_mod
from yawkit.host.spec import xfloat as xf
from yawkit.host.spec.fixed_format import ODO_MOVED, ODO_REST, ODO_SOFT_STAGE, ODO_STAGES
from yawkit.host.spec.xfloat import XF

FAMILIES = tuple(name for name, sc in SCENARIOS.items() if sc.family)
FIELDS = gf.ODO_FIELDS
COMMANDS = ("reset_yaw", "recalibrate")
VARIANTS = {
    "temp": ({}, True),
    # the time regressor; a heading threshold other than 1 sigma (a product by 1 is exact)
    "time": ({"filter": {"odo_soft_heading_sigmas": 1.5}}, False),
    "block4_time": ({"filter": {"odo_block_samples": 4}}, False),
    # a steep slope prior and a regressor without lag: the slope's share of a rest
    # block's spread (h_k^2 P_kk) decides rotations during a warm-up
    "steep_slope": ({"filter": {"odo_slope_sd_dps_per_c": 1.0, "odo_temp_lag_log2": 0}}, True),
    # a gate wider than the guard's NIS clip (16): the clip acts
    "block64_wide_gate": ({"filter": {"odo_block_samples": 64, "odo_gate_sigma": 6.0}}, True),
    # another full scale (every Q constant), the chip and an encoder turned round, a
    # scale correction, the exact sliding window of one block (the window's other branch)
    "fs500_turned": ({"gyro": {"full_scale_dps": 500, "sign": -1, "scale_correction": 0.996},
                      "encoders": {"left_sign": -1},
                      "filter": {"window_samples": 10, "window_blocks": 1}}, True),
}

_modules: dict = {}


def stage_of(task: str) -> int:
    """The stage (1..) that runs task (in a block with ticks, or else in one without)."""
    return next(k + 1 for k, (moved, rest) in enumerate(zip(ODO_MOVED, ODO_REST))
                if task in moved + rest)


def variant_profile(name: str):
    sections, has_temp = VARIANTS[name]
    prof = profile_mod.default()
    return (prof.replace(**sections) if sections else prof), has_temp


def native(prof, has_temp: bool) -> NativeOdoFilter:
    key = (prof.to_toml(), has_temp)
    if key not in _modules:
        _modules[key] = build_odo(prof, has_temp, strict=True).module
    return NativeOdoFilter(_modules[key])


# ----------------------------------------------------------------- the two states

def _xf(v) -> tuple[int, int]:
    return (int(v.m), int(v.e))


BLOCK_FIELDS = ("u_sum", "u_int_sum", "bused_sum", "escrow_q", "escrow_u", "g_sq", "g_sum",
                "g_isum", "e_arc", "e_spin", "e_edge", "x_ticks", "last_diff", "n", "n_int",
                "ticks", "all_settled", "escrow_n")
WORK_XF = ("g_deg", "e_deg", "var_block", "d_incr", "sh", "hold_var", "inv_s", "nu")
WORK_XF_ARRAYS = ("vd", "vc", "ph")
WORK_INT = ("release_u", "shift", "release_n", "release_prev_n", "learn", "fuse", "hold",
            "update")
STATE_XF = ("innov", "noise_var", "nis_ema", "b_used", "c_out", "sd_var0", "pend_g",
            "pend_var", "rest_xb", "rest_rvar", "rest_s0", "rest_kk", "rest_bk")
STATE_INT = ("yaw48", "turn_q", "c_out48", "pend_u", "escrow_prev_q", "escrow_prev_u",
             "eps0_q", "b_used_q",
             "u", "u_ref", "quiet", "settle_needed", "split_i", "u_started", "quiet_blocks",
             "rotating", "guarded", "rock_left", "pending", "escrow_prev_n", "stage")


def c_state(nf: NativeOdoFilter) -> dict:
    s = nf.state
    out: dict = {"x": [_xf(v) for v in s.x], "p": [_xf(v) for v in s.p]}
    for name in STATE_XF:
        out[name] = _xf(getattr(s, name))
    for name in STATE_INT:
        out[name] = int(getattr(s, name))
    for blk in ("acc", "done"):
        b = getattr(s, blk)
        out[blk] = {name: int(getattr(b, name)) for name in BLOCK_FIELDS}
    out["work"] = {**{n: _xf(getattr(s.work, n)) for n in WORK_XF},
                   **{n: [_xf(v) for v in getattr(s.work, n)] for n in WORK_XF_ARRAYS},
                   **{n: int(getattr(s.work, n)) for n in WORK_INT}}
    out["calib"] = (int(s.calib_sum), int(s.calib_count))
    ring = nf.ffi.typeof(s).item.fields
    names = {f[0] for f in ring}
    window = {"part": (int(s.part_left), int(s.part_right), int(s.part_count))}
    if "ring_left" in names:
        window["ring"] = (list(s.ring_left), list(s.ring_right), int(s.ring_sum_left),
                          int(s.ring_sum_right), int(s.ring_index))
    out["window"] = window
    out["split"] = ([(int(a), int(b)) for a, b in zip(s.split_left_ring, s.split_right_ring)],
                    int(s.split_left), int(s.split_right))
    return out


def model_state(m: gf.GyroOdometryFixedFilter) -> dict:
    out: dict = {"x": [tuple(v) for v in m.x], "p": [tuple(v) for v in m.p]}
    for name in STATE_XF:
        out[name] = tuple(getattr(m, name))
    for name in STATE_INT:
        out[name] = int(getattr(m, name))
    for blk in ("acc", "done"):
        b = getattr(m, blk)
        out[blk] = {name: int(getattr(b, name)) for name in BLOCK_FIELDS}
    out["work"] = {**{n: tuple(getattr(m.work, n)) for n in WORK_XF},
                   **{n: [tuple(v) for v in getattr(m.work, n)] for n in WORK_XF_ARRAYS},
                   **{n: int(getattr(m.work, n)) for n in WORK_INT}}
    out["calib"] = (m.calib.total_lsb, m.calib.count)
    w = m.front.window
    window = {"part": (w.part_left, w.part_right, w.part_count)}
    if w.blocks > 1:
        window["ring"] = (list(w.ring_left), list(w.ring_right), w.ring_sum_left,
                          w.ring_sum_right, w.ring_index)
    out["window"] = window
    out["split"] = ([tuple(v) for v in m.split_ring], m.split_left, m.split_right)
    return out


class Pair:
    """The model and the C in lockstep; any difference fails at the step that makes it."""

    def __init__(self, prof, has_temp: bool, tag: str = "", check_state: bool = True):
        self.prof, self.has_temp, self.tag = prof, has_temp, tag
        self.model = gf.GyroOdometryFixedFilter(prof, has_temp)
        self.native = native(prof, has_temp)
        self.check_state_each_step = check_state
        self.steps = 0
        self.hit: dict[str, int] = {}
        self.check_state("power-on")

    def check_state(self, when: str) -> None:
        c, m = c_state(self.native), model_state(self.model)
        bad = {k: (m[k], c[k]) for k in c if c[k] != m[k]}
        assert not bad, f"{self.tag} step {self.steps} ({when}): state (model, C) differs: {bad}"

    def note(self, before: gf.GyroOdometryFixedFilter, out: gf.OdoStep) -> None:
        m, h = self.model, self.hit

        def count(name: str, cond: bool) -> None:
            h[name] = h.get(name, 0) + int(bool(cond))

        for name, bit in (("fused", go.FLAG_FUSED), ("rejected", go.FLAG_REJECTED),
                          ("halted", go.FLAG_HALTED), ("rotating", go.FLAG_ROTATING),
                          ("guarded", go.FLAG_GUARDED), ("calibrating", mv.FLAG_CALIBRATING),
                          ("enc_range", mv.FLAG_ENC_RANGE)):
            count(name, out.flags & bit)
        count("unguarded_again", (before.guarded and not m.guarded))
        # the stages of before's block this step ran: its next one, or at a block's end
        # (the next block's stage 1 ran: stage 2 is next) all those left over
        ended = m.stage == 2
        ran = set(range(before.stage, ODO_STAGES + 1) if ended else (before.stage,)) - {0}

        def work(task: str):
            """The work of the block whose task ran in this step, or None."""
            if stage_of(task) in ran:
                return before.work
            return m.work if ended and stage_of(task) == 1 else None

        w = work("v")
        count("release", w is not None and (w.release_n or w.release_prev_n))
        w = work("learn")
        count("learn", w is not None and w.learn)
        count("rock", m.rock_left > 0)
        w = work("fuse")
        count("held", w is not None and w.hold)
        w = work("recentre")
        count("recentred", w is not None and w.shift != 0)
        count("backdated", work("soft") is not None and m.b_used_q != before.b_used_q)
        # stages left over at a block's end, run before the next block's first
        count("two_stages", ended and before.stage != 0)

    def step(self, g: int, d_left: int = 0, d_right: int = 0, temp: int = 0) -> gf.OdoStep:
        before = copy.deepcopy(self.model)
        expected = self.model.step(g, d_left, d_right, temp)
        got = self.native.step(g, d_left, d_right, temp)
        self.steps += 1
        assert expected == got, (f"{self.tag} step {self.steps} in ({g}, {d_left}, {d_right}, "
                                 f"{temp}): model {expected}, C {got}")
        if self.check_state_each_step:
            self.check_state("after the step")
        self.note(before, expected)
        return expected

    def command(self, name: str) -> None:
        getattr(self.model, name)()
        getattr(self.native, name)()
        self.check_state(f"after {name}")

    def clone(self, tag: str) -> Pair:
        twin = copy.copy(self)
        twin.tag = f"{self.tag} / {tag}"
        twin.model = copy.deepcopy(self.model)
        twin.native = NativeOdoFilter(self.native.module)
        self.native.ffi.memmove(twin.native.state, self.native.state, self.native.state_size)
        twin.hit = dict(self.hit)
        twin.check_state("cloned")
        return twin


# ----------------------------------------------------------------- scenario

def noisy(rng, n: int, level: float, sd: float) -> np.ndarray:
    return np.clip(np.round(level + rng.normal(0, sd, n)), -32768, 32767).astype(int)


def scenario(pair: Pair, rng, temp0: int = -3000) -> None:
    """Every path: calibration, rest (held, fused, halted), motion blocks (the gate, the
    guard), spins, a hand turn, a warm-up, saturation."""
    z = pair.model.z
    n, top = z.block_samples, pair.prof.encoders.max_ticks_per_sample
    sens = pair.prof.sensitivity_lsb_per_dps
    temp = float(temp0)
    signs = (pair.prof.gyro.sign, pair.prof.encoders.left_sign, pair.prof.encoders.right_sign)

    def s(g: int, d_left: int, d_right: int, t: int) -> None:
        """A sample as the robot does it (z up, forward positive), sent as the profile's
        hardware delivers it."""
        pair.step(int(np.clip(signs[0] * g, -32768, 32767)), signs[1] * d_left,
                  signs[2] * d_right, t)

    def rest(k: int, level: float, sd: float = 3.0, dtemp: float = 0.0) -> None:
        nonlocal temp
        for g in noisy(rng, k, level, sd):
            temp += dtemp
            s(int(g), 0, 0, int(np.clip(round(temp), -32768, 32767)))

    def drive(k: int, level: float, ticks=(3, 3), sd: float = 3.0, dtemp: float = 0.0) -> None:
        nonlocal temp
        for g in noisy(rng, k, level, sd):
            temp += dtemp
            s(int(g), ticks[0], ticks[1], int(np.clip(round(temp), -32768, 32767)))

    rest(z.calib_samples, 20)                                   # calibration
    rest(z.halt + 8 * n, 21)                                    # rest: held, fused, halted
    drive(6 * n + 3, 21)                                        # straight: escrow released
    rest(z.settle_spin + 6 * n, 22)
    drive(2 * n, 21 + 40 * sens, (-4, 4))                       # a spin, its rocking noise
    for wheels in ((1, 3), (-1, 3), (2, 5), (3, -1), (0, 2)):   # the split's edges: |dR - dL|
        drive(n + 1, 21 + 5 * sens, wheels)                     # at 1, 2 and 3 x |dR + dL|
    rest(z.settle_spin + 6 * n, 22, dtemp=2.0)                  # warming: re-centring
    drive(n, 21 + 30 * sens, (3, 3))                            # a slip: gyro turns alone
    drive(4 * n, 21, (3, 3))
    rest(z.halt + 6 * n, 21)
    rest(3 * n, 21 + 20 * sens)                                 # a hand turn, wheels still
    rest(z.halt + 10 * n, 21)
    # A model that does not fit: the gyro off the encoders by 2.5-3.5 sigma of the
    # block's innovation (read from the model), of random sign: the guard; then a model that
    # fits, with a stop now and then: the guard off again.
    period = pair.prof.tick_period_s
    for k in range(200):
        sigma = math.sqrt(xf.to_float(pair.model.p[gf.pidx(go.D, go.D)])
                          + xf.to_float(pair.model.k["r_quant"]))
        off = (2.5 + 0.5 * (k % 3)) * rng.choice([-1, 1]) * sigma / (n * period)
        drive(n, 21 + off * sens, (3, 3), sd=1.0)
        if pair.model.guarded:
            break
    for k in range(400):
        if k % 40 == 39:            # a stop now and then: its rest blocks correct the bias
            rest(z.halt + 4 * n, 21, sd=1.0)      # that the consider updates leave alone
        drive(n, 21, (3, 3), sd=1.0)
        if not pair.model.guarded:
            break
    for rate in (0.5, 1.0, 2.0, 4.0, 8.0, 16.0):                # turns during a warm-up:
        rest(z.halt + 2 * n, 21)                                # rest, then blocks whose
        rest(2 * n, 21 + rate * sens, dtemp=40.0)               # gyro and slope terms vie
    drive(2 * n, 32767, (top + 20, -top - 20))                  # saturation
    drive(2 * n, -32768, (-top, top))
    rest(z.halt + 3 * n, 21, dtemp=-20000.0 / n)                # the temperature's ends
    rest(2 * n, 21, dtemp=30000.0 / n)
    rest(z.halt + 4 * n, 21)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_every_path_step_by_step(variant):
    """The scenario through the step API, the whole state compared after every step; it
    reaches every path it aims at."""
    prof, has_temp = variant_profile(variant)
    pair = Pair(prof, has_temp, variant)
    scenario(pair, np.random.default_rng(1))
    want = ["fused", "rejected", "halted", "rotating", "guarded", "unguarded_again",
            "calibrating", "enc_range", "release", "learn", "rock", "held", "backdated"]
    if has_temp:
        want.append("recentred")
    if pair.model.z.block_samples < ODO_STAGES:
        want.append("two_stages")
    missing = [k for k in want if not pair.hit.get(k)]
    assert not missing, (missing, pair.hit)


@pytest.mark.parametrize("command", COMMANDS)
def test_commands_at_every_stage(command):
    """The command before each stage of the pipeline (and with none pending), each
    followed by the scenario: the state and outputs stay identical."""
    prof, has_temp = variant_profile("temp")
    pair = Pair(prof, has_temp, "main", check_state=False)
    rng = np.random.default_rng(3)
    z = pair.model.z
    for g in noisy(rng, z.calib_samples + z.halt + 6 * z.block_samples, 20, 3):
        pair.step(int(g), 0, 0, -2000)
    for g in noisy(rng, 3 * z.block_samples, 20, 3):
        pair.step(int(g), 3, 3, -2000)
    seen = set()
    while len(seen) < ODO_STAGES:
        pair.step(int(noisy(rng, 1, 20, 3)[0]), 3, 3, -2000)
        stage = pair.model.stage
        if stage in seen:
            continue
        seen.add(stage)
        branch = pair.clone(f"{command} before stage {stage}")
        branch.check_state_each_step = True
        branch.command(command)
        scenario(branch, np.random.default_rng(10 + stage))
    assert seen == {0, *range(2, ODO_STAGES + 1)}


# ----------------------------------------------------------------- family runs

@pytest.mark.parametrize("family", FAMILIES)
def test_family_runs_are_bit_identical(family):
    """120 s of every family through the batch API (the temperature regressor where the
    log has one, and the time regressor): every output field of every step."""
    log = simulate(family, profile_mod.default(), duration_s=120.0, seed=4)
    d_left, d_right = log.increments()
    for has_temp in ((True, False) if log.temp is not None else (False,)):
        model = gf.GyroOdometryFixedFilter(log.profile, has_temp)
        expected = model.run_arrays(log.gyro_z, d_left, d_right, log.temp)
        got = native(log.profile, has_temp).run_arrays(log.gyro_z, d_left, d_right, log.temp)
        for name in FIELDS:
            a, b = np.asarray(expected[name]), got[name].astype(np.int64)
            bad = np.flatnonzero(a != b)
            assert bad.size == 0, (family, has_temp, name, bad[:3], a[bad[:3]], b[bad[:3]])
        flags = np.asarray(expected["flags"])
        assert np.any(flags & go.FLAG_FUSED) and np.any(flags & go.FLAG_HALTED)


# ----------------------------------------------------------------- hypothesis

int16 = st.integers(-32768, 32767)


def segments(top: int):
    ticks = st.integers(-top - 3, top + 3)
    return st.lists(st.tuples(
        st.sampled_from(["rest", "rest", "drive", "spin", "turn"]),
        st.sampled_from([1, 3, 4, 5, 15, 16, 17, 25, 64, 65]) | st.integers(1, 120),
        st.sampled_from([-32768, -9000, -1, 0, 1, 20, 9000, 32767]) | int16,   # gyro level
        st.sampled_from([0, 1, 3, 30, 3000]),                                    # gyro sd
        st.sampled_from([-32768, -3000, 0, 32767]) | int16,                      # temp start
        st.sampled_from([0, 1, -1, 9, -300, 4000]),                              # temp step
        st.tuples(ticks, ticks)), min_size=1, max_size=12)


def expand(segs, seed: int):
    rng = np.random.default_rng(seed)
    gyro, dl, dr, temps = [], [], [], []
    for kind, length, level, sd, t0, dt, (a, b) in segs:
        gyro += list(noisy(rng, length, level, sd))
        wheels = {"rest": (0, 0), "turn": (0, 0), "spin": (a, -a)}.get(kind, (a, b))
        if kind == "drive" and rng.random() < 0.5:
            wheels = (a, a)
        dl += [wheels[0]] * length
        dr += [wheels[1]] * length
        temps += list(np.clip(t0 + dt * np.arange(length), -32768, 32767))
    return (np.array(gyro), np.array(dl), np.array(dr), np.array(temps))


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_hypothesis_inputs(variant):
    """Generated inputs: extreme gyro levels and noise, encoder increments up to and beyond
    the profile's max_ticks_per_sample, temperatures at both ends of int16 and jumping;
    calibration on them as well. Every output of every step identical, and the states at
    the end."""
    prof, has_temp = variant_profile(variant)
    top = prof.encoders.max_ticks_per_sample

    @settings(max_examples=25, deadline=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(segs=segments(top), seed=st.integers(0, 2 ** 16),
           calib=st.sampled_from([0, 1]), command=st.sampled_from([None, *COMMANDS]),
           at=st.integers(0, 400))
    def check(segs, seed, calib, command, at):
        gyro, dl, dr, temps = expand(segs, seed)
        model = gf.GyroOdometryFixedFilter(prof, has_temp)
        nf = native(prof, has_temp)
        if calib:       # calibrated on a still start first, so the rest is filtered
            n0 = model.z.calib_samples
            for f in (model, nf):
                f.run_arrays(np.full(n0, 20), np.zeros(n0, int), np.zeros(n0, int),
                             np.zeros(n0, int))
        cut = min(at, len(gyro))
        parts = [(0, cut), (cut, len(gyro))]
        for k, (lo, hi) in enumerate(parts):
            if k and command:
                getattr(model, command)()
                getattr(nf, command)()
            expected = model.run_arrays(gyro[lo:hi], dl[lo:hi], dr[lo:hi], temps[lo:hi])
            got = nf.run_arrays(gyro[lo:hi], dl[lo:hi], dr[lo:hi], temps[lo:hi])
            for name in FIELDS:
                a, b = np.asarray(expected[name], dtype=np.int64), got[name].astype(np.int64)
                bad = np.flatnonzero(a != b)
                assert bad.size == 0, (name, lo + bad[:3], a[bad[:3]], b[bad[:3]])
        m, c = model_state(model), c_state(nf)
        assert m == c, {k: (m[k], c[k]) for k in m if m[k] != c[k]}

    check()


def test_state_comparison_can_fail():
    """The state comparison sees a one-ulp difference in any xfloat of the state."""
    prof, has_temp = variant_profile("temp")
    pair = Pair(prof, has_temp, "probe")
    for _ in range(pair.model.z.calib_samples + 40):
        pair.step(20, 0, 0, 100)
    m = pair.model.p[gf.pidx(go.B, go.B)]
    pair.model.p[gf.pidx(go.B, go.B)] = XF(m.m + 1, m.e)
    with pytest.raises(AssertionError):
        pair.check_state("tampered")


# ----------------------------------------------------------------- the clamps

def _inject(pair: Pair, **values) -> None:
    """The same value written into the model's and the C's state (ints, or XF for an
    xfloat; x_B, x_C and p_BB, p_CC name entries of x and P)."""
    s = pair.native.state
    for name, v in values.items():
        if name.startswith(("x_", "p_")):
            index = {"B": go.B, "C": go.C}[name[2:]]
            if name[0] == "x":
                pair.model.x[index] = v
                s.x[index].m, s.x[index].e = v.m, v.e
            else:
                k = gf.pidx(index, index)
                pair.model.p[k] = v
                s.p[k].m, s.p[k].e = v.m, v.e
        else:
            setattr(pair.model, name, v)
            setattr(s, name, v)
    pair.check_state("injected")


def test_output_clamps_are_reached():
    """States no run reaches in a test's time (an hour-long spin, a bias of 10^5 deg/s),
    written into both: the sigma saturates at 2^32 - 1 (65536 deg), the bias in use at
    ODO_B_MAX and the heading correction at ODO_C48_MAX, the same in the C and the model."""
    prof, has_temp = variant_profile("temp")
    pair = Pair(prof, has_temp, "clamps")
    n0 = pair.model.z.calib_samples
    for _ in range(n0 + 40):
        pair.step(20, 0, 0, 100)
    _inject(pair, turn_q=1 << 55)
    out = pair.step(20, 0, 0, 100)
    assert out.yaw_sd_q16 == (1 << 32) - 1
    _inject(pair, turn_q=-(1 << 55))
    assert pair.step(20, 0, 0, 100).yaw_sd_q16 == (1 << 32) - 1
    _inject(pair, turn_q=0)
    for sign in (1, -1):
        huge = xf.from_float(sign * 1e5)
        tiny = xf.from_float(1e-12)
        _inject(pair, x_B=huge, x_C=xf.from_float(sign * 1e9), p_B=tiny, p_C=tiny)
        while pair.model.stage != ODO_SOFT_STAGE:   # to the stage that applies them
            pair.step(20, 0, 0, 100)
        out = pair.step(20, 0, 0, 100)
        assert abs(pair.model.b_used_q) == 1 << 28 and out.bias_q == -sign * (1 << 28)
        assert abs(pair.model.c_out48) == 1 << 62


def test_heading_threshold_edges_are_reached():
    """The heading correction's threshold sqrt(h^2 P_cc + h_m^2 min(P_cm^2 / P_mm, P_cc))
    where no run takes it (P is positive definite there, so P_cm^2 / P_mm <= P_cc up to
    rounding): P_mm <= 0 (the mismatch's part taken as 0) and P_cm^2 / P_mm > P_cc (taken
    as P_cc), written into both before the stage that applies them; the same in the C and
    the model, and the correction the one each branch gives."""
    prof, has_temp = variant_profile("temp")
    pair = Pair(prof, has_temp, "heading threshold")
    for _ in range(pair.model.z.calib_samples + 40):
        pair.step(20, 0, 0, 100)
    k = pair.model.k
    x_c = xf.from_float(5.0)
    for p_cc, p_cm, p_mm, capped in ((1.0, 10.0, -1.0, False), (1.0, 10.0, 0.0, False),
                                     (1.0, 10.0, 1.0, True)):
        while pair.model.stage != ODO_SOFT_STAGE:      # the next stage runs "soft"
            pair.step(20, 0, 0, 100)
        s, m = pair.native.state, pair.model
        for (i, j), v in (((go.C, go.C), p_cc), ((go.C, go.M), p_cm), ((go.M, go.M), p_mm)):
            m.p[gf.pidx(i, j)] = xf.from_float(v)
            s.p[gf.pidx(i, j)].m, s.p[gf.pidx(i, j)].e = m.p[gf.pidx(i, j)]
        m.x[go.C] = x_c
        s.x[go.C].m, s.x[go.C].e = x_c
        pair.check_state("injected")
        pair.step(20, 0, 0, 100)
        cc, x_now = m.p[gf.pidx(go.C, go.C)], m.x[go.C]     # as "soft" read them
        thr = xf.sqrt(xf.add(xf.mul(k["soft_heading2"], cc),
                             xf.mul(k["soft_mismatch2"], cc if capped else xf.ZERO)))
        assert xf.gt(cc, xf.ZERO) and m.c_out == xf.soft(x_now, thr), (p_cc, p_cm, p_mm)
    for _ in range(4 * pair.model.z.block_samples):
        pair.step(20, 0, 0, 100)


def test_quiet_counter_saturates():
    """The samples since the last tick saturate at 0xFFFF (22 minutes without a tick at
    50 Hz, written into both): the next samples keep it there, the same in the C and the
    model; a tick restarts it."""
    prof, has_temp = variant_profile("temp")
    pair = Pair(prof, has_temp, "quiet")
    for _ in range(pair.model.z.calib_samples + 40):
        pair.step(20, 0, 0, 100)
    _inject(pair, quiet=gf.QUIET_MAX - 1)
    for _ in range(3):
        pair.step(20, 0, 0, 100)
        assert pair.model.quiet == gf.QUIET_MAX
    pair.step(20, 1, 1, 100)
    assert pair.model.quiet == 0

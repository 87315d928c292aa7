"""Nobody else steers the kit: reset-yaw and recalibrate are refused while the wheels move
unless forced (docs/firmware.md, "Commands while driving"; host/kit/motion.py).

The virtual kit runs the firmware on a robot that stands still (its calibration), spins
from 4 s to 10 s and stands still again, an encoder resting on an edge (one count back
and forth) from 11 s. Commands arrive while it spins, just after it stopped and at rest.
The firmware before refused nothing (the reset while spinning zeroed the yaw) and ignored
a command with a flags byte (the forced one did nothing)."""
from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import numpy as np
import pytest
import zaru_kit

from yawkit.codegen import virtual_kit as vk
from yawkit.host.cli import main as cli
from yawkit.host.cli import verify as cli_verify
from yawkit.host.kit import frames as fr
from yawkit.host.kit import link as link_mod
from yawkit.host.kit import replay, verify
from yawkit.host.kit.motion import Motion, moving_after, still_ticks

# zaru's firmware for this module's tests (tests/zaru_kit.py)
profile, firmware_build, profile_toml = (zaru_kit.profile, zaru_kit.firmware_build,
                                         zaru_kit.profile_toml)

HZ = 50
SPIN_LSB = 1965                  # 15 deg/s at the tests' +-250 deg/s
SPIN_COUNTS = 4                  # per wheel and tick, opposite ways



def guard_log(n_s: float = 14.0, spin=(4.0, 10.0), jitter_from_s: float = 11.0):
    n = round(n_s * HZ)
    t = np.arange(n) / HZ
    spinning = (t >= spin[0]) & (t < spin[1])
    gyro = np.where(spinning, SPIN_LSB, 0)
    d_left = np.where(spinning, -SPIN_COUNTS, 0)
    d_right = np.where(spinning, SPIN_COUNTS, 0)
    rest = np.flatnonzero(t >= jitter_from_s)
    if rest.size:
        d_left[rest] = np.where((rest - rest[0]) % 2 == 0, 1, -1)      # an edge's jitter
    d_left[0] = d_right[0] = 0
    return vk.log_from_increments(gyro, d_left, d_right, sample_hz=HZ)


def handling_tick(r: vk.SimResult, t_rx: float, n_bytes: int, profile) -> int:
    """The tick whose handle_commands() took a command sent at t_rx: the first to rise
    after its last byte (the bytes must not arrive during a tick's work)."""
    f_cpu = profile.kit.f_cpu_hz
    byte = 11 * f_cpu / profile.kit.baud
    first, last = t_rx * f_cpu, t_rx * f_cpu + (n_bytes + 1) * byte
    for rise, busy in zip(r.ticks["rise_cycle"].tolist(), r.ticks["busy_cycles"].tolist()):
        assert not (first <= rise + busy and rise <= last), "command arrives during a tick"
    return int(np.flatnonzero(r.ticks["rise_cycle"] > last)[0])


# (time, command, force, refused?)
COMMANDS = [
    (6.005, fr.CMD_RESET_YAW, False, True),        # spinning
    (6.505, fr.CMD_RECALIBRATE, False, True),      # spinning
    (7.005, fr.CMD_RESET_YAW, True, False),        # spinning, forced
    (7.505, fr.CMD_PING, False, False),            # ping is always answered
    (10.205, fr.CMD_RESET_YAW, False, True),       # stopped 0.2 s ago: not yet still
    (12.005, fr.CMD_RESET_YAW, False, False),      # at rest (an encoder jittering)
    (12.505, fr.CMD_RECALIBRATE, False, False),    # at rest
]


@pytest.fixture(scope="module")
def guard_run(firmware_build, harness, profile):
    log = guard_log()
    rx = [(t, fr.encode_command(c, force)) for t, c, force, _ in COMMANDS]
    r = vk.run(firmware_build.elf, log, profile=profile, harness=harness, rx=rx)
    assert not r.crashed and r.stop_reason == "log_done", r.summary()
    ticks = [handling_tick(r, t, len(data), profile) for (t, data) in rx]
    order = fr.FrameDecoder().feed(r.uart)
    samples = [f for f in order if isinstance(f, fr.SampleFrame)]
    assert [f.seq for f in samples] == list(range(len(log)))
    return r, order, samples, ticks


def _step_deg(f: fr.SampleFrame, profile) -> float:
    return (abs(f.gyro_z) + 1000) / profile.sensitivity_lsb_per_dps / HZ


def test_state_commands_are_refused_while_the_wheels_move(guard_run, profile):
    r, order, s, ticks = guard_run
    replies = [f for f in order if isinstance(f, fr.ReplyFrame)]
    refused = [(c, k) for (_, c, _, no), k in zip(COMMANDS, ticks) if no]
    # one refusal reply for each, right after the sample frame of the tick that took it
    at = [i for i, f in enumerate(order) if fr.is_refusal(f)]
    assert [order[i].command for i in at] == [c for c, _ in refused]
    for i, (_, k) in zip(at, refused):
        assert order[i - 1] is s[k]
    deg = np.array([f.yaw_deg for f in s])
    for _, k in refused:
        # nothing changed: no command flag, the yaw goes on, no calibration
        assert not s[k + 1].kit_flags & (fr.KIT_CMD_RESET_YAW | fr.KIT_CMD_RECAL)
        assert abs(deg[k + 1]) > 20 and abs(deg[k + 1] - deg[k]) < _step_deg(s[k + 1], profile)
        assert not s[k + 1].filter_flags & link_mod.FILTER_CALIBRATING
    # the ping was answered while the robot spun
    ping = [f for f in replies if f.command == fr.CMD_PING]
    assert len(ping) == 1 and ping[0].text.startswith("yawkit-fw ")


def test_a_forced_command_acts_while_driving_and_one_at_rest_acts(guard_run, profile):
    r, order, s, ticks = guard_run
    deg = np.array([f.yaw_deg for f in s])
    acted = [(c, k) for (_, c, _, no), k in zip(COMMANDS, ticks) if not no and c != fr.CMD_PING]
    flagged = [i for i, f in enumerate(s)
               if f.kit_flags & (fr.KIT_CMD_RESET_YAW | fr.KIT_CMD_RECAL)]
    assert flagged == [k + 1 for _, k in acted]
    for c, k in acted:
        if c == fr.CMD_RESET_YAW:
            assert s[k + 1].kit_flags & fr.KIT_CMD_RESET_YAW
            assert abs(deg[k]) > 20 and abs(deg[k + 1]) < _step_deg(s[k + 1], profile)
        else:
            assert s[k + 1].kit_flags & fr.KIT_CMD_RECAL
            assert s[k + 1].filter_flags & link_mod.FILTER_CALIBRATING
    # the forced reset came while the wheels turned, the others at rest
    forced_tick = ticks[2]
    assert abs(s[forced_tick].d_left) == SPIN_COUNTS


def test_the_refusals_follow_the_documented_rule(guard_run, profile):
    """host/kit/motion.py fed the frames says, for every command, what the kit did."""
    r, order, s, ticks = guard_run
    moving = moving_after(s, profile.kit.sample_hz)
    # what the kit did with each state command: a refusal reply after frame k, or the
    # command's flag on frame k + 1
    refused = {(order[i].command, order[i - 1].seq) for i, f in enumerate(order)
               if fr.is_refusal(f)}
    flag = {fr.CMD_RESET_YAW: fr.KIT_CMD_RESET_YAW, fr.CMD_RECALIBRATE: fr.KIT_CMD_RECAL}
    for (_, c, force, _), k in zip(COMMANDS, ticks):
        if c == fr.CMD_PING:
            continue
        did_refuse = (c, s[k].seq) in refused
        assert did_refuse != bool(s[k + 1].kit_flags & flag[c]), (c, k)
        assert did_refuse == (moving[k] and not force), (c, k)
    # still from 0.5 s after the stop, jitter or not; moving from the boot until then
    stop = round(10.0 * HZ)
    assert not any(moving[stop + still_ticks(HZ):])
    assert all(moving[stop - 10:stop + still_ticks(HZ) - 1])
    assert all(moving[:still_ticks(HZ)])


def test_the_recording_verifies_with_its_refusals(guard_run, profile, profile_toml, tmp_path):
    r, order, s, ticks = guard_run
    res = replay.replay(s, profile)
    assert res.identical, res.summary()
    assert res.commands_flagged == 3
    path = tmp_path / "guard.bin"
    path.write_bytes(r.uart)
    v = verify.verify(path, profile)
    assert v.identical, [p.describe() for p in v.problems]
    assert any(n.startswith("3 commands refused by the kit while the wheels moved") for n in
               v.notes), v.notes
    out = io.StringIO()
    args = cli.build_parser().parse_args(["verify", str(path), "--profile",
                                              str(profile_toml)])
    assert cli_verify.cmd_verify(args, out) == 0, out.getvalue()
    assert "note: 3 commands refused" in out.getvalue()


def test_verify_finds_a_refusal_the_counts_do_not_explain(guard_run, profile, tmp_path):
    """A refusal reply placed after a frame of the robot at rest is not what the kit
    sends: verify says so (the counts are in every frame)."""
    r, order, s, ticks = guard_run
    at_rest = s[round(13.5 * HZ)]
    cut = r.uart.index(fr.encode_sample(at_rest)) + fr.SAMPLE_FRAME_SIZE
    bad = r.uart[:cut] + fr.encode_reply(fr.CMD_RESET_YAW, fr.REFUSED_TEXT) + r.uart[cut:]
    path = tmp_path / "bad.bin"
    path.write_bytes(bad)
    v = verify.verify(path, profile)
    assert not v.identical
    assert [p.what for p in v.problems] == [
        "the kit refused a reset-yaw command although the encoder counts show the wheels "
        "still for 0.5 s (the firmware refuses only while they move: host/kit/motion.py)"]


# --------------------------------------------------------------------------- host side

def test_force_is_a_flags_byte():
    assert fr.encode_command(fr.CMD_RESET_YAW, force=True) == fr.encode_frame(0x10, b"\x01")
    assert fr.encode_command(fr.CMD_RECALIBRATE) == fr.encode_frame(0x11)
    with pytest.raises(ValueError, match="never refused"):
        fr.encode_command(fr.CMD_PING, force=True)
    data = fr.encode_command(fr.CMD_RECALIBRATE, force=True)
    assert fr.decode_frames(data) == [fr.RawFrame(fr.CMD_RECALIBRATE, b"\x01")]
    assert fr.is_refusal(fr.ReplyFrame(fr.CMD_RESET_YAW, fr.REFUSED_TEXT))
    assert not fr.is_refusal(fr.ReplyFrame(fr.CMD_PING, fr.REFUSED_TEXT))


def test_motion_rule():
    m = Motion(HZ)
    assert m.window == 25 and m.moving
    m.boot()
    for _ in range(24):
        m.update(0, 0)
    assert m.moving
    m.update(0, 0)
    assert not m.moving
    for d in (1, -1) * 50:                  # an edge's jitter: never a move
        m.update(d, 0)
    assert not m.moving
    m.update(0, 1)
    m.update(0, 1)                          # a creep of two counts is
    assert m.moving and m.still == 0
    m.boot()
    for _ in range(30):
        m.update(0, 0)
    m.update(-2, 0)                         # two counts in one tick
    assert m.moving
    m.lost()
    assert not m.known
    m.update(0, 5)
    assert m.known


def test_refusal_text_matches_the_firmware():
    h = (Path(__file__).resolve().parents[1] / "firmware" / "avr" / "frame.h").read_text()
    assert re.search(r'#define FRAME_REFUSED_TEXT\s+"([^"]*)"', h).group(1) == fr.REFUSED_TEXT
    assert int(re.search(r"#define FRAME_CMD_FORCE\s+(0x[0-9a-fA-F]+)u", h).group(1), 0) \
        == fr.CMD_FORCE


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(argv)
    return code, out.getvalue(), err.getvalue()


def test_cli_reset_is_refused_while_driving_and_forced(firmware_build, harness, profile,
                                                       profile_toml):
    """`yawkit reset` on a spinning robot: refused with the message (after asking again
    until --timeout); `--force` resets the yaw."""
    log = guard_log(n_s=120.0, spin=(3.5, 120.0), jitter_from_s=200.0)
    kit = vk.VirtualKit(firmware_build.elf, log, profile=profile, harness=harness,
                        realtime=1.0)
    port = kit.start()
    prof = ["--profile", str(profile_toml)]
    try:
        with link_mod.open_link(port, profile=profile) as link:
            seen = link.wait_for_sample(lambda f: f.has_sample and abs(f.yaw_deg) > 5, 30.0)
        assert seen is not None
        code, out, err = run_cli(["reset", "--port", port, "--timeout", "1", *prof])
        assert code == 1, (out, err)
        assert err.startswith("yawkit reset: refused: the wheels are moving; --force to send "
                              "anyway (the kit refused it ")
        code, out, err = run_cli(["recalibrate", "--port", port, "--timeout", "1", *prof])
        assert code == 1 and "yawkit recalibrate: refused: the wheels are moving" in err
        code, out, err = run_cli(["reset", "--port", port, "--force", *prof])
        assert code == 0, err
        m = re.match(r"yaw reset: ([+-][\d.]+) deg \(seq \d+\) -> ([+-][\d.]+) deg", out)
        assert m and abs(float(m.group(1))) > 5 and abs(float(m.group(2))) < 1.5
    finally:
        kit.stop()

"""A kit recording scored right: evaluate, report and calibrate-scale skip its NO_SAMPLE
rows (a tick without a gyro sample is not a rate of 0: not in the start-up calibration,
not in the integration) and say how many; the kit's own yaw (yaw_deg) is the method
`kit` wherever the log has it, and absent, without error, where it has not."""
from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest
import zaru_kit
from test_scale_calibration import cut, spin_log

from yawkit.host import logio
from yawkit.host.cli import main as cli
from yawkit.host.compare import methods, recording
from yawkit.host.compare.scale_calibration import CalibrationError, calibrate_scale
from yawkit.host.kit import frames as fr
from yawkit.host.kit.recorder import Recorder
from yawkit.host.logio import Log
from yawkit.host.sim.simulate import simulate
from yawkit.host.spec.fixed import FixedFilter

# zaru's firmware for this module's tests (tests/zaru_kit.py)
profile, firmware_build, profile_toml = (zaru_kit.profile, zaru_kit.firmware_build,
                                         zaru_kit.profile_toml)

BOOT_ROWS = 13          # the kit's first ticks, while the MPU-6050 starts
DROPOUT = 1000          # a bus error mid-run



def _run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def kit_run(profile, tmp_path_factory):
    """A recording as `yawkit record` writes it (host/kit/recorder.py) of a kit that steps
    the fixed-point model: BOOT_ROWS NO_SAMPLE rows at boot (gyro_z and temp 0), one more
    at DROPOUT (its ticks travel in it); and the same samples without those rows, written
    as a plain log (a gap where DROPOUT was), the reference."""
    root = tmp_path_factory.mktemp("kit_run")
    sim = simulate("cleaning", profile, duration_s=60, seed=3)
    d_left, d_right = (np.diff(a, prepend=a[:1]) for a in (sim.enc_left, sim.enc_right))
    assert sim.temp is not None
    filt = FixedFilter(profile)
    rec = Recorder(root / "rec.csv", profile.kit.sample_hz)
    held = (0, 0, 0, 0)
    for i in range(len(sim)):
        if i < BOOT_ROWS or i == DROPOUT:
            flags = fr.KIT_NO_SAMPLE | (fr.KIT_SENSOR_MISSING if i < BOOT_ROWS else
                                        fr.KIT_I2C_ERROR) | (fr.KIT_BOOT if i == 0 else 0)
            rec.add(fr.SampleFrame(i, flags, 0, 0, int(d_left[i]), int(d_right[i]), *held))
            continue
        s = filt.step(int(sim.gyro_z[i]), int(d_left[i]), int(d_right[i]), int(sim.temp[i]))
        held = (s.yaw_bam, s.bias_q, s.manoeuvre, s.flags)
        rec.add(fr.SampleFrame(i, 0, int(sim.gyro_z[i]), int(sim.temp[i]), int(d_left[i]),
                               int(d_right[i]), *held))
    rec.flush()
    rec.close()
    keep = np.ones(len(sim), dtype=bool)
    keep[:BOOT_ROWS] = False
    keep[DROPOUT] = False
    enc_l, enc_r = np.cumsum(d_left), np.cumsum(d_right)     # the recorder's running sums
    logio.write(root / "plain.csv", Log(t=sim.t[keep], gyro_z=sim.gyro_z[keep],
                                        enc_left=enc_l[keep], enc_right=enc_r[keep],
                                        temp=sim.temp[keep]))
    (root / "profile.toml").write_text(profile.to_toml())
    return root


def test_no_sample_rows_enter_neither_the_calibration_nor_the_integration(kit_run):
    prof = str(kit_run / "profile.toml")
    names = "raw,augmented,zaru,encoder"
    code, out, err = _run(["evaluate", str(kit_run / "rec.csv"), "--profile", prof,
                           "--methods", names, "--json"])
    assert code == 0, err
    got = json.loads(out)
    code, out, err_plain = _run(["evaluate", str(kit_run / "plain.csv"), "--profile", prof,
                                 "--methods", names, "--json", "--allow-gaps"])
    assert code == 0, err_plain
    want = json.loads(out)
    for name in names.split(","):
        assert got[name]["final_yaw_deg"] == pytest.approx(want[name]["final_yaw_deg"],
                                                           abs=1e-9), name
    assert (f"note: {kit_run / 'rec.csv'}: {BOOT_ROWS + 1} NO_SAMPLE rows skipped (lines "
            f"2-{BOOT_ROWS + 1}, {DROPOUT + 2}; kit_flags 0x08") in err
    assert "enter neither the start-up calibration nor the integration" in err


def test_the_kits_own_yaw_is_the_method_kit(kit_run):
    code, out, err = _run(["evaluate", str(kit_run / "rec.csv"), "--profile",
                           str(kit_run / "profile.toml"), "--json"])
    assert code == 0, err
    result = json.loads(out)
    assert list(result) == ["kit", *methods.DEFAULT_METHODS]
    rec = logio.read(kit_run / "rec.csv")
    yaw = np.degrees(np.unwrap(np.radians(rec.extra["yaw_deg"].astype(float))))
    assert result["kit"]["final_yaw_deg"] == pytest.approx(yaw[-1], abs=1e-9)
    assert result["kit"]["still_bias_residual_dpm"] is None       # the frames carry no offset
    # the kit steps the profile's method at its values: the float reference of it is near
    method = recording.KIT_METHOD
    assert abs(result[method]["final_yaw_deg"] - result["zaru"]["final_yaw_deg"]) < 2.0


def test_report_draws_the_kit_and_says_what_it_skipped(kit_run, tmp_path):
    code, out, err = _run(["report", str(kit_run / "rec.csv"), "--profile",
                           str(kit_run / "profile.toml"), "--methods", "kit,zaru,encoder",
                           "-o", str(tmp_path / "rep")])
    assert code == 0, err
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "| kit |" in text
    assert f"{BOOT_ROWS + 1} NO_SAMPLE rows skipped" in text
    assert f"{len(logio.read(kit_run / 'plain.csv'))} samples" in text


def test_a_log_without_the_kits_yaw_has_no_kit_method_and_asking_for_it_is_an_error(
        kit_run):
    code, out, err = _run(["evaluate", str(kit_run / "plain.csv"), "--profile",
                           str(kit_run / "profile.toml"), "--allow-gaps", "--json"])
    assert code == 0, err
    assert "kit" not in json.loads(out) and "NO_SAMPLE" not in err
    code, out, err = _run(["evaluate", str(kit_run / "plain.csv"), "--profile",
                           str(kit_run / "profile.toml"), "--allow-gaps", "--methods", "kit"])
    assert code == 2
    assert "method kit is the kit's own yaw, the column yaw_deg" in err
    code, _, err = _run(["evaluate", str(kit_run / "plain.csv"), "--profile",
                         str(kit_run / "profile.toml"), "--allow-gaps", "--methods", "kitt"])
    assert code == 2 and "known:" in err and "kit" in err.split("known:")[1]


def _with_flags(log: Log, flags: np.ndarray) -> Log:
    return Log(t=log.t, gyro_z=log.gyro_z, enc_left=log.enc_left, enc_right=log.enc_right,
               temp=log.temp, extra={"kit_flags": flags}, source="r.csv")


def test_bad_kit_flags_are_named():
    n = 200
    base = Log(t=np.arange(n) / 50, gyro_z=np.zeros(n, np.int64),
               enc_left=np.zeros(n, np.int64), enc_right=np.zeros(n, np.int64))
    flags = np.zeros(n)
    flags[5] = 1.5
    with pytest.raises(logio.LogError, match=r"r.csv:7: column 'kit_flags': 1.5 is not a whole"):
        recording.skip_no_sample(_with_flags(base, flags))
    ints = np.zeros(n, np.int64)
    ints[9] = 300
    with pytest.raises(logio.LogError, match=r"r.csv:11: column 'kit_flags': 300 is outside"):
        recording.skip_no_sample(_with_flags(base, ints))
    with pytest.raises(logio.LogError, match=r"every one of its 200 rows is NO_SAMPLE"):
        recording.skip_no_sample(_with_flags(base, np.full(n, fr.KIT_NO_SAMPLE, np.int64)))
    same, none = recording.skip_no_sample(base)
    assert same is base and none.count == 0


def test_calibrate_scale_skips_the_boot_rows_and_refuses_one_inside_the_spin(profile):
    log = spin_log(profile)
    flags = np.zeros(len(log), dtype=np.int64)
    flags[:BOOT_ROWS] = fr.KIT_NO_SAMPLE | fr.KIT_SENSOR_MISSING
    gyro = log.gyro_z.copy()
    gyro[:BOOT_ROWS] = 0                          # as the recorder writes them
    booted = Log(t=log.t, gyro_z=gyro, enc_left=log.enc_left, enc_right=log.enc_right,
                 temp=log.temp, extra={"kit_flags": flags}, source=log.source)
    # the rows at boot are in the rest before the spin, whose mean is the bias: skipped
    got = calibrate_scale(booted, profile, turns=10)
    want = calibrate_scale(cut(log, BOOT_ROWS, len(log)), profile, turns=10)
    assert got.no_sample_skipped == BOOT_ROWS
    assert got.scale_correction == pytest.approx(want.scale_correction, rel=1e-12)
    assert got.bias_before_dps == pytest.approx(want.bias_before_dps, rel=1e-12)
    flags[1234] = fr.KIT_NO_SAMPLE | fr.KIT_I2C_ERROR
    with pytest.raises(CalibrationError, match=r"synthetic.csv:1236: the kit had no gyro "
                                               r"sample \(kit_flags NO_SAMPLE\) at t = 24.68 s"):
        calibrate_scale(booted, profile, turns=10)


def _span_log(tmp_path, rows: list[tuple[int, int, int, int, int]]) -> Log:
    """A recording's columns that the evaluation reads: (gyro_z, enc_left, enc_right,
    kit_flags, span) per row, 20 ms apart."""
    path = tmp_path / "span.csv"
    path.write_text("t,gyro_z,enc_left,enc_right,kit_flags,span\n" + "".join(
        f"{i * 0.02:.2f},{g},{le},{ri},{f},{s}\n" for i, (g, le, ri, f, s) in enumerate(rows)))
    return logio.read(path)


def test_a_step_over_a_gap_stands_for_every_period_it_covers(tmp_path):
    # the kit missed two ticks (NO_SAMPLE), then read their samples late and stepped three
    # times with the span's mean and the increments split: the host does the same, so the
    # gap's rotation is integrated instead of two periods of it being skipped
    ns = fr.KIT_NO_SAMPLE | fr.KIT_I2C_ERROR
    log = _span_log(tmp_path, [(100, 0, 0, 0, 1), (0, 5, -1, ns, 1), (0, 9, -3, ns, 1),
                               (300, 13, -4, 0, 3), (120, 14, -4, 0, 1)])
    kept, skipped = recording.skip_no_sample(log)
    assert skipped.count == 0 and len(kept) == 5
    assert list(kept.gyro_z) == [100, 300, 300, 300, 120]
    # 13 counts over 3 steps: 5, 4, 4 (the first |remainder| steps one more); -4: -2, -1, -1
    assert list(kept.enc_left) == [0, 5, 9, 13, 14]
    assert list(kept.enc_right) == [0, -2, -3, -4, -4]


def test_a_span_without_its_no_sample_rows_is_an_error_naming_the_line(tmp_path):
    ns = fr.KIT_NO_SAMPLE
    log = _span_log(tmp_path, [(100, 0, 0, 0, 1), (0, 1, 1, ns, 1), (300, 2, 2, 0, 3)])
    with pytest.raises(logio.LogError, match=r"span.csv:4: column 'span': a step over 3 "
                                             r"periods needs the 2 rows before it"):
        recording.skip_no_sample(log)

"""The log CSV: round trip, and errors that name the line."""
import math
import re
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from yawkit.host import logio


def make_log(n=10, hz=50):
    return logio.Log(t=np.arange(n) / hz, gyro_z=np.arange(n) - 5,
                     enc_left=np.arange(n) * 2, enc_right=np.arange(n) * 3,
                     yaw_true=np.linspace(0, 1, n))


def test_round_trip(tmp_path):
    path = tmp_path / "log.csv"
    log = make_log()
    logio.write(path, log, extra_columns={"note": np.arange(10)})
    back = logio.read(path, sample_hz=50)
    assert np.array_equal(back.gyro_z, log.gyro_z)
    assert np.array_equal(back.enc_right, log.enc_right)
    assert np.allclose(back.yaw_true, log.yaw_true)
    assert "note" in back.extra
    d_left, d_right = back.increments()
    assert d_left[0] == 0 and np.all(d_left[1:] == 2) and np.all(d_right[1:] == 3)


def write_text(tmp_path, text):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    return path


HEADER = "t,gyro_z,enc_left,enc_right\n"


@pytest.mark.parametrize("body, match", [
    ("t,gyro_z,enc_left\n0,1,2\n", r"bad.csv:1: missing column\(s\) enc_right"),
    (HEADER + "0,1,2,3\n0.02,x,2,3\n", r"bad.csv:3: column 'gyro_z': 'x' is not a number"),
    (HEADER + "0,1,2,3\n0.02,1.5,2,3\n", r"bad.csv:3: column 'gyro_z'.*not a whole number"),
    (HEADER + "0,1,2,3\n0.02,40000,2,3\n", r"bad.csv:3: .*outside int16"),
    (HEADER + "0,1,2,3\n0.02,1,2,3\n0.01,1,2,3\n", r"bad.csv:4: time goes backwards"),
    (HEADER + "0,1,2,3\n0.02,1,2,3\n0.1,1,2,3\n", r"bad.csv:4: gap in time .*3 samples missing"),
    (HEADER + "0,1,2,3\n0.01,1,2,3\n", r"bad.csv:3: sample spacing 0.010000 s disagrees"),
    (HEADER + "0,1,2,3\n0.02,1,2\n", r"bad.csv:3: 3 cells, the header has 4"),
    ("", r"bad.csv:1: empty file"),
    (HEADER, r"no samples"),
])
def test_malformed_logs_name_the_line(tmp_path, body, match):
    with pytest.raises(logio.LogError, match=match):
        logio.read(write_text(tmp_path, body), sample_hz=50)


def test_gaps_pass_with_a_warning_that_counts(tmp_path):
    path = write_text(tmp_path, HEADER + "0,1,2,3\n0.02,1,2,3\n0.1,1,2,3\n0.2,1,2,3\n")
    with pytest.warns(logio.GapWarning, match="7 samples missing in 2 gaps"):
        log = logio.read(path, sample_hz=50, allow_gaps=True)
    assert log.missing_samples == 7


def test_other_columns_ignored_and_truth_required(tmp_path):
    path = write_text(tmp_path, "foo,t,gyro_z,enc_left,enc_right\n9,0,1,2,3\n9,0.02,1,2,3\n")
    log = logio.read(path, sample_hz=50)
    with pytest.raises(logio.LogError, match="no 'yaw_true' column"):
        log.require_truth()


def test_other_columns_are_numbers_kept_as_integers_or_floats(tmp_path):
    path = write_text(tmp_path, "t,gyro_z,enc_left,enc_right,x,seq\n"
                      "0,1,2,3,0.5,7\n0.02,1,2,3,2,8\n")
    log = logio.read(path, sample_hz=50)
    assert log.extra["x"].dtype.kind == "f" and list(log.extra["x"]) == [0.5, 2.0]
    assert log.extra["seq"].dtype.kind == "i" and list(log.extra["seq"]) == [7, 8]


def test_line_numbers_count_blank_rows_and_huge_values_are_errors(tmp_path):
    path = write_text(tmp_path, HEADER + "0,1,2,3\n\n\n0.02,40000,2,3\n")
    with pytest.raises(logio.LogError, match=r"bad.csv:5: column 'gyro_z': 40000"):
        logio.read(path, sample_hz=50)
    path = write_text(tmp_path, HEADER + "0,1,2,3\n\n0.1,1,2,3\n")
    with pytest.raises(logio.LogError, match=r"bad.csv:4: gap in time"):
        logio.read(path, sample_hz=50)
    path = write_text(tmp_path, HEADER + "0,1e20,2,3\n")
    with pytest.raises(logio.LogError, match=r"bad.csv:2: column 'gyro_z': '1e20' is not a "
                                             r"whole number"):
        logio.read(path, sample_hz=50)


def test_evaluate_warns_about_limited_encoder_increments(tmp_path, capsys):
    from yawkit.host.cli import main as cli
    from yawkit.host.sim import simulate
    from yawkit.host.spec import profile

    log = simulate.simulate("cleaning", profile.default(), duration_s=20, seed=1)
    log.enc_left[300:] += 150                      # one jump of 150 ticks at sample 300
    path = tmp_path / "jump.csv"
    logio.write(path, log)
    assert cli.main(["evaluate", str(path), "--methods", "augmented"]) == 0
    err = capsys.readouterr().err
    assert "1 samples have an encoder increment beyond [encoders] max_ticks_per_sample = 100" \
        in err and "line 302" in err


# Each of the following was read wrong before (issue 11: a log refuses what it cannot read
# right): the message names the file, the line and what is wrong.

@pytest.mark.parametrize("body, match", [
    # extra columns are checked as docs/formats.md says (they were kept as text)
    ("t,gyro_z,enc_left,enc_right,note\n0,1,2,3,4\n0.02,1,2,3,abc\n",
     r"bad.csv:3: column 'note': 'abc' is not a number"),
    ("t,gyro_z,enc_left,enc_right,note\n0,1,2,3,nan\n",
     r"bad.csv:2: column 'note': 'nan' is not a finite number"),
    # temp is the chip's int16 TEMP_OUT
    ("t,gyro_z,enc_left,enc_right,temp\n0,1,2,3,-521\n0.02,1,2,3,40000\n",
     r"bad.csv:3: column 'temp': 40000 is outside int16 \[-32768, 32767\]"),
    ("t,gyro_z,enc_left,enc_right,temp\n0,1,2,3,-32769\n",
     r"bad.csv:2: column 'temp': -32769 is outside int16"),
    # a true yaw no evaluation can score
    (HEADER[:-1] + ",yaw_true\n0,1,2,3,0\n0.02,1,2,3,1e300\n",
     r"bad.csv:3: column 'yaw_true': 1e\+300 is outside \[-1e\+09, 1e\+09\] deg"),
    # Python's float() takes digit separators and other scripts' digits: not numbers here
    (HEADER + "0,1,2,3\n0.02,1_0,2,3\n", r"bad.csv:3: column 'gyro_z': '1_0' is not a number"),
    (HEADER + "0,1,2,3\n0.02,1,2,\u0661\u0662\n",
     r"bad.csv:3: column 'enc_right': '\u0661\u0662' is not a number"),
    (HEADER + "0_0,1,2,3\n", r"bad.csv:2: column 't': '0_0' is not a number"),
    # the same name twice: which one is meant cannot be known (the last one was taken)
    ("t,gyro_z,enc_left,enc_right,gyro_z\n0,1,2,3,4\n",
     r"bad.csv:1: column 'gyro_z' appears twice in the header \(columns 2 and 5\)"),
    ("t,gyro_z,enc_left,enc_right,\n0,1,2,3,4\n", r"bad.csv:1: column 5 of the header has no name"),
    # the first wrong cell in file order: row, then column
    (HEADER + "0,1,2,3\n0.02,1,2,x\n0.04,y,2,3\n", r"bad.csv:3: column 'enc_right': 'x'"),
    (HEADER + "0,1,2,3\n0.02,1,2,3\n0.04,1,2\n0.06,x,2,3\n", r"bad.csv:4: 3 cells"),
    (HEADER + "0,1,2,3\n0.02,x,2,3\n0.04,1,2\n", r"bad.csv:3: column 'gyro_z': 'x'"),
    (HEADER + "0,1,2,3\n,,,\n0.02, ,2,3\n", r"bad.csv:4: column 'gyro_z': '' is not a number"),
])
def test_cells_read_wrong_before_are_errors_naming_the_line(tmp_path, body, match):
    with pytest.raises(logio.LogError, match=match):
        logio.read(write_text(tmp_path, body), sample_hz=50)


def test_a_huge_cell_is_an_error_not_a_traceback(tmp_path):
    # the csv module stopped at 128 KB with "_csv.Error: field larger than field limit"
    path = write_text(tmp_path, HEADER + "0,1,2,3\n0.02," + "x" * 200_000 + ",2,3\n")
    with pytest.raises(logio.LogError, match=r"bad.csv:3: column 'gyro_z': 'xxxx.*\.\.\. "
                                             r"\(200000 characters\) is not a number"):
        logio.read(path, sample_hz=50)
    # a long cell that is a number is read as one
    path = write_text(tmp_path, HEADER + "0,1,2,3\n0.02," + "0" * 200_000 + "7,2,3\n")
    assert list(logio.read(path, sample_hz=50).gyro_z) == [1, 7]


def test_utf8_byte_order_mark_is_read_as_without(tmp_path):
    # it gave "missing column(s) t" while the header shown had t
    plain = write_text(tmp_path, HEADER + "0,1,2,3\n0.02,4,5,6\n")
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    a, b = logio.read(plain, sample_hz=50), logio.read(bom, sample_hz=50)
    assert list(b.gyro_z) == list(a.gyro_z) == [1, 4] and list(b.lines) == [2, 3]


def test_text_that_is_not_utf8_names_file_and_line(tmp_path):
    # a bare "'utf-8' codec can't decode byte 0xe9" before
    path = tmp_path / "bad.csv"
    path.write_bytes(b"t,gyro_z,enc_left,enc_right,temp\xe9rature\n0,1,2,3,4\n")
    with pytest.raises(logio.LogError, match=r"bad.csv:1: the header is not UTF-8 text "
                                             r"\(byte 0xe9 at column 33\)"):
        logio.read(path)
    path.write_bytes(HEADER.encode() + b"0,1,2,3\n0.02,1,2,caf\xe9\n")
    with pytest.raises(logio.LogError, match=r"bad.csv:3: column 'enc_right': b'caf\\xe9' is "
                                             r"not UTF-8 text"):
        logio.read(path)
    path.write_bytes("t,gyro_z,enc_left,enc_right\n0,1,2,3\n".encode("utf-16"))
    with pytest.raises(logio.LogError, match=r"bad.csv:1: the header is not UTF-8.*UTF-16"):
        logio.read(path)


@pytest.mark.parametrize("profile_hz", [40, 45, 49, 51, 55, 62])
def test_a_log_at_another_rate_than_the_profile_is_refused(tmp_path, profile_hz):
    # every spacing of a 50 Hz log is within a quarter period of 40 ... 62 Hz: it passed
    path = tmp_path / "run.csv"
    logio.write(path, make_log(n=200, hz=50))
    assert len(logio.read(path, sample_hz=50)) == 200
    with pytest.raises(logio.LogError, match=rf"run.csv: lines 2-201: the mean sample spacing "
                                             rf"0.020000 s \(50.000 Hz\) disagrees with the "
                                             rf"profile's {profile_hz} Hz"):
        logio.read(path, sample_hz=profile_hz)


def test_rate_check_leaves_room_for_jitter_and_gaps(tmp_path):
    rng = np.random.default_rng(3)
    log = make_log(n=400, hz=50)
    log.t = log.t + rng.uniform(-0.002, 0.002, len(log.t))      # +-0.1 period on each stamp
    path = tmp_path / "jitter.csv"
    logio.write(path, log)
    assert len(logio.read(path, sample_hz=50)) == 400
    log = make_log(n=400, hz=50)
    keep = np.r_[0:100, 150:400]
    gappy = logio.Log(t=log.t[keep], gyro_z=log.gyro_z[keep], enc_left=log.enc_left[keep],
                      enc_right=log.enc_right[keep])
    logio.write(path, gappy)
    with pytest.warns(logio.GapWarning, match="50 samples missing in 1 gaps"):
        assert len(logio.read(path, sample_hz=50, allow_gaps=True)) == 350


def test_quotes_crlf_and_spaces_read_as_plain(tmp_path):
    plain = logio.read(write_text(tmp_path, "t,gyro_z,enc_left,enc_right,x\n0,1,2,3,0.5\n"
                                            "0.02,-4,5,6,7\n"), sample_hz=50)
    other = tmp_path / "other.csv"
    other.write_bytes(b'"t","gyro_z",enc_left, enc_right ,x\r\n"0",1,2,3,0.5\r\n'
                      b'\r\n 0.02 ,"-4",5,6,\t7\r\n')
    log = logio.read(other, sample_hz=50)
    for name in ("t", "gyro_z", "enc_left", "enc_right"):
        assert np.array_equal(getattr(log, name), getattr(plain, name))
    assert np.array_equal(log.extra["x"], plain.extra["x"]) and list(log.lines) == [2, 4]
    with pytest.raises(logio.LogError, match=r"other.csv:3: column 'gyro_z': '1_0'"):
        other.write_bytes(b't,gyro_z,enc_left,enc_right\n0,1,2,3\n0.02,"1_0",2,3\n')
        logio.read(other)


def test_blocks_give_the_same_log_and_the_same_lines(tmp_path, monkeypatch):
    from yawkit.host.sim import simulate
    from yawkit.host.spec import profile

    path = tmp_path / "run.csv"
    logio.write(path, simulate.simulate("cleaning", profile.default(), duration_s=20, seed=2))
    whole = logio.read(path, sample_hz=50)
    monkeypatch.setattr(logio, "BLOCK_BYTES", 997)       # lines cut across blocks
    pieces = logio.read(path, sample_hz=50)
    for name in ("t", "gyro_z", "enc_left", "enc_right", "temp", "yaw_true", "lines"):
        assert np.array_equal(getattr(whole, name), getattr(pieces, name))
        assert getattr(whole, name).dtype == getattr(pieces, name).dtype
    assert whole.extra.keys() == pieces.extra.keys()
    assert all(np.array_equal(whole.extra[k], pieces.extra[k]) for k in whole.extra)
    lines = path.read_text().splitlines()
    lines[700] = lines[700].replace(",", ",x", 1)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(logio.LogError, match=r"run.csv:701: column 'gyro_z': 'x"):
        logio.read(path, sample_hz=50)


def test_columns_filled_in_place_grow_when_the_room_guessed_is_short(tmp_path, monkeypatch):
    # the columns are written into arrays sized from the file's size; a guess too short
    # (a pipe, a file still growing) makes more room: the same log, the same dtypes
    from yawkit.host.sim import simulate
    from yawkit.host.spec import profile

    path = tmp_path / "run.csv"
    log = simulate.simulate("cleaning", profile.default(), duration_s=20, seed=3)
    logio.write(path, log, extra_columns={"seq": np.arange(len(log)) - 7,
                                          "half": np.arange(len(log)) / 2})
    whole = logio.read(path, sample_hz=50)
    assert whole.extra["seq"].dtype == np.int64 and whole.extra["half"].dtype == np.float64
    assert np.array_equal(whole.extra["seq"], np.arange(len(log)) - 7)
    monkeypatch.setattr(logio, "BLOCK_BYTES", 1500)
    monkeypatch.setattr(logio._Reader, "_capacity", lambda self, rows: 1)
    grown = logio.read(path, sample_hz=50)
    monkeypatch.undo()
    monkeypatch.setattr(logio, "BLOCK_BYTES", 1500)
    monkeypatch.setattr(logio, "_file_size", lambda handle: 0)
    unsized = logio.read(path, sample_hz=50)
    for other in (grown, unsized):
        for name in ("t", "gyro_z", "enc_left", "enc_right", "temp", "yaw_true", "lines"):
            a, b = getattr(whole, name), getattr(other, name)
            assert a.dtype == b.dtype and np.array_equal(a, b), name
        assert whole.extra.keys() == other.extra.keys()
        for k in whole.extra:
            assert whole.extra[k].dtype == other.extra[k].dtype
            assert np.array_equal(whole.extra[k], other.extra[k]), k


def test_evaluate_refuses_a_log_no_longer_than_the_calibration(tmp_path, capsys):
    # every filter calibrated to the end, its yaw held at 0, and the scores said nothing
    from yawkit.host.cli import main as cli
    from yawkit.host.sim import simulate
    from yawkit.host.spec import profile

    log = simulate.simulate("cleaning", profile.default(), duration_s=2.56, seed=1)
    path = tmp_path / "short.csv"
    logio.write(path, log)
    assert len(log) == profile.default().filter.calib_samples == 128
    assert cli.main(["evaluate", str(path), "--profile", str(tmp_path / "none.toml")]) == 2
    capsys.readouterr()
    assert cli.main(["evaluate", str(path), "--methods", "augmented"]) == 2
    err = capsys.readouterr().err
    assert "short.csv: 128 samples (2.56 s at 50 Hz), no more than the start-up calibration" \
        in err and "[filter] calib_samples = 128" in err
    kit = tmp_path / "kit.toml"
    kit.write_text("[filter]\ncalib_samples = 64\n")
    assert cli.main(["evaluate", str(path), "--methods", "augmented", "--profile",
                     str(kit)]) == 0


DECIMAL = re.compile(r"[ \t]*[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?[ \t]*")


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.function_scoped_fixture])
@given(cell=st.text(alphabet="0123456789+-.eE \tinfatyINFATY_\u0661", max_size=8))
def test_a_cell_is_read_as_a_number_exactly_when_it_is_one(tmp_path, cell):
    # either path (numpy's parser for a block of number bytes, the cell-by-cell checks for
    # the rest) takes the decimal numbers Python's float() takes, and nothing else
    path = tmp_path / "cell.csv"
    path.write_text("t,gyro_z,enc_left,enc_right,x\n0,1,2,3,0\n0.02,1,2,3," + cell + "\n")
    want = float(cell) if DECIMAL.fullmatch(cell) else None
    if want is not None and math.isfinite(want):
        assert logio.read(path, sample_hz=50).extra["x"][1] == want
    else:
        with pytest.raises(logio.LogError, match=r"cell.csv:3: column 'x': .* not a "
                                                 r"(finite )?number"):
            logio.read(path, sample_hz=50)


def test_evaluate_does_not_import_matplotlib(tmp_path):
    # only report draws figures; evaluate paid about 0.3 s for matplotlib at every call
    path = tmp_path / "run.csv"
    logio.write(path, make_log(n=200))
    code = ("import sys\nfrom yawkit.host.cli import main\n"
            f"assert main.main(['evaluate', {str(path)!r}, '--methods', 'raw']) == 0\n"
            "print('matplotlib' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip().splitlines()[-1] == "False"


def test_a_gyro_only_log_is_read_and_written_without_encoder_columns(tmp_path):
    path = tmp_path / "gyro.csv"
    path.write_text("t,gyro_z,temp\n0,5,100\n0.02,-3,101\n0.04,7,102\n")
    log = logio.read(path, sample_hz=50)
    assert not log.has_encoders
    assert log.gyro_z.tolist() == [5, -3, 7] and log.temp.tolist() == [100, 101, 102]
    assert log.enc_left.tolist() == [0, 0, 0] and log.enc_right.tolist() == [0, 0, 0]
    out = tmp_path / "back.csv"
    logio.write(out, log)
    assert out.read_text().splitlines()[0] == "t,gyro_z,temp"
    assert not logio.read(out, sample_hz=50).has_encoders
    assert logio.read(write_text(tmp_path, HEADER + "0,1,2,3\n"), sample_hz=50).has_encoders


@pytest.mark.parametrize("header, missing", [("t,gyro_z,enc_left", "enc_right"),
                                             ("t,gyro_z,enc_right", "enc_left")])
def test_one_encoder_column_alone_is_refused(tmp_path, header, missing):
    body = header + "\n0,1,2\n"
    with pytest.raises(logio.LogError, match=rf"bad.csv:1: missing column\(s\) {missing} "
                       r"\(with enc_\w+: the encoder columns come as a pair, or neither"):
        logio.read(write_text(tmp_path, body), sample_hz=50)

"""Kit profile loading and validation: every error names file, key, value and range."""
import pytest

from yawkit.host.spec import profile as prof
from yawkit.host.spec.fixed_format import FixedFormatError, fixed_params


def write(tmp_path, text):
    path = tmp_path / "kit.toml"
    path.write_text(text)
    return path


def test_default_profile_has_the_required_keys():
    p = prof.default()
    assert p.kit.sample_hz == 50
    assert p.gyro.full_scale_dps == 250
    assert p.sensitivity_lsb_per_dps == 131.0
    assert p.encoders.ticks_per_rev > 0 and p.encoders.wheel_diameter_m > 0
    assert p.encoders.wheelbase_m > 0
    assert p.filter.method == "gyro-odometry"


def test_partial_profile_takes_defaults(tmp_path):
    p = prof.load(write(tmp_path, "[kit]\nsample_hz = 50\n[filter]\nmethod = \"ehdr\"\n"))
    assert p.filter.method == "ehdr"
    assert p.filter.theta_dps == prof.FilterConfig().theta_dps


@pytest.mark.parametrize("text, pieces", [
    ("[filter]\ntheta_dps = -1.0\n", ["kit.toml", "[filter] theta_dps = -1.0",
                                      "[0.05, 20.0] deg/s"]),
    ("[filter]\nmethod = \"kalman\"\n", ["[filter] method = 'kalman'",
                                         "'raw', 'hdr', 'ehdr', 'augmented'"]),
    ("[gyro]\nfull_scale_dps = 300\n", ["[gyro] full_scale_dps = 300", "250, 500"]),
    ("[kit]\nsample_hz = \"fifty\"\n", ["[kit] sample_hz = 'fifty'", "expected an integer"]),
    ("[kit]\nsample_hz = 50.5\n", ["sample_hz = 50.5", "expected an integer"]),
    ("[encoders]\nticks_per_rev = true\n", ["ticks_per_rev = True", "expected a number"]),
    ("[filter]\nbogus = 1\n", ["[filter] unknown key 'bogus'", "theta_dps"]),
    ("[motors]\nx = 1\n", ["unknown section [motors]"]),
    ("[filter]\ncalib_samples = 100\n", ["calib_samples = 100", "power of two"]),
    ("[filter]\nwindow_samples = 50\nwindow_blocks = 3\n", ["window_blocks = 3", "divide"]),
    ("[encoders]\nleft_a = \"PD3\"\nright_a = \"PD3\"\n", ["right_a", "different INT"]),
    ("[encoders]\nleft_b = \"PC4\"\n", ["left_b = 'PC4'", "SDA"]),
    ("[kit\n", ["not valid TOML"]),
])
def test_bad_profiles_name_key_value_and_range(tmp_path, text, pieces):
    path = write(tmp_path, text)
    with pytest.raises(prof.ProfileError) as err:
        prof.load(path)
    for piece in pieces:
        assert piece in str(err.value)
    assert str(path) in str(err.value)


def test_missing_file():
    with pytest.raises(prof.ProfileError, match="cannot read profile"):
        prof.load("no/such/kit.toml")


def test_toml_round_trip(tmp_path):
    p = prof.default().replace(filter={"theta_dps": 2.5})
    q = prof.load(write(tmp_path, p.to_toml()))
    assert q.to_dict() == p.to_dict()


def test_straight_threshold_in_ticks():
    p = prof.default().replace(filter={"straight_rate_dps": 0.2, "window_samples": 50})
    # 0.2 deg/s over a 1 s window on a 235 mm wheelbase with 0.4446 mm ticks: 1.85 ticks.
    assert p.n_straight_ticks == 1
    assert p.replace(filter={"straight_rate_dps": 0.3}).n_straight_ticks == 2


def test_unrepresentable_values_are_clear_errors():
    p = prof.default().replace(filter={"method": "augmented"})   # i_c: the paper's methods
    with pytest.raises(FixedFormatError, match=r"\[filter\] i_c_dps = 1e-05 .*representable"):
        fixed_params(p.replace(filter={"i_c_dps": 1e-5}))
    with pytest.raises(FixedFormatError, match=r"\[kit\] sample_hz = 50 .*full_scale_dps = "
                                               r"2000.*representable: \[178"):
        fixed_params(p.replace(gyro={"full_scale_dps": 2000}, filter={"i_c_dps": 0.001}))
    fixed_params(p.replace(gyro={"full_scale_dps": 2000}, kit={"sample_hz": 200},
                           filter={"i_c_dps": 0.001}))


def test_fixed_point_limits_are_checked_on_load(tmp_path):
    with pytest.raises(FixedFormatError, match=r"\[kit\] sample_hz = 50 cannot be "
                                               r"represented.*full_scale_dps = 2000"):
        prof.load(write(tmp_path, "[gyro]\nfull_scale_dps = 2000\n"))
    with pytest.raises(FixedFormatError, match=r"\[filter\] i_c_dps = 0.0001 cannot be "
                                               r"represented"):
        prof.load(write(tmp_path, "[gyro]\nfull_scale_dps = 2000\n[kit]\nsample_hz = 200\n"
                                  "[filter]\nmethod = \"augmented\"\n"))


def test_block_longer_than_the_counter(tmp_path):
    with pytest.raises(prof.ProfileError, match=r"window_blocks = 1: blocks of 512 samples"):
        prof.load(write(tmp_path, "[filter]\nwindow_samples = 512\nwindow_blocks = 1\n"
                                  "[encoders]\nmax_ticks_per_sample = 30\n"))


def test_profile_text_that_is_not_utf8_names_line_and_column(tmp_path):
    # a bare "'utf-8' codec can't decode byte 0xe9 in position 11" before, without the file
    path = tmp_path / "kit.toml"
    path.write_bytes(b"[kit]\n# caf\xe9\nsample_hz = 50\n")
    with pytest.raises(prof.ProfileError, match=r"kit.toml: not UTF-8 text \(byte 0xe9 at "
                                                r"line 2, column 6\): a TOML file is UTF-8"):
        prof.load(path)


def test_profile_with_a_utf8_byte_order_mark_reads_as_without(tmp_path):
    # "not valid TOML: Invalid statement (at line 1, column 1)" before
    path = tmp_path / "kit.toml"
    path.write_bytes(b"\xef\xbb\xbf[kit]\nsample_hz = 100\n")
    assert prof.load(path).kit.sample_hz == 100


# --------------------------------------------------------------------------- the gyro's range

def test_a_full_scale_below_the_top_spin_rate_is_refused_naming_the_range_to_choose(tmp_path):
    # kit.toml's robot: 65 mm wheels at 146 rpm on a 0.2 m wheelbase spin at 285 deg/s;
    # at +-250 the fastest spins clipped and nothing said so
    text = ("[gyro]\nfull_scale_dps = 250\n[encoders]\nwheel_diameter_m = 0.065\n"
            "wheelbase_m = 0.2\nmax_wheel_rpm = 146\nmode = \"x2\"\nticks_per_rev = 1326\n")
    with pytest.raises(prof.ProfileError) as err:
        prof.load(write(tmp_path, text))
    msg = str(err.value)
    assert msg.startswith(f"{tmp_path / 'kit.toml'}: [gyro] full_scale_dps = 250: below the "
                          "robot's top spin rate, 285 deg/s (on the spot, both wheels at "
                          "[encoders] max_wheel_rpm = 146: 2 v / wheelbase_m 0.2 with v = pi "
                          "x wheel_diameter_m 0.065 x rpm / 60)")
    assert msg.endswith("saturates the gyro at +-32767 LSB and loses the rest; choose "
                        "full_scale_dps = 500 (or 1000, 2000)")
    fits = prof.load(write(tmp_path, text.replace("= 250", "= 500")))
    assert fits.top_spin_rate_dps == pytest.approx(284.7)


def test_no_range_covers_a_spin_beyond_2000_dps():
    with pytest.raises(prof.ProfileError, match=r"top spin rate, 5850 deg/s .*no range of the "
                       r"MPU-6050 \(250, 500, 1000, 2000\) covers it: lower max_wheel_rpm"):
        prof.load(None).replace(encoders={"max_wheel_rpm": 3000.0})


def test_the_packaged_profiles_cover_their_robots_spins():
    kit, c2 = prof.load(None), prof.packaged("create2.toml")
    # DFRobot FIT0277: 146 rpm at 12 V without load; the Create 2: 500 mm/s a wheel
    assert kit.encoders.max_wheel_rpm == 146.0 and kit.gyro.full_scale_dps == 500
    assert c2.encoders.max_wheel_rpm / 60 * 3.14159265 * 0.072 == pytest.approx(0.5, abs=1e-3)
    assert 240 < c2.top_spin_rate_dps <= c2.gyro.full_scale_dps == 250
    assert 280 < kit.top_spin_rate_dps <= kit.gyro.full_scale_dps


def test_a_top_speed_not_given_checks_nothing():
    p = prof.default()
    assert p.encoders.max_wheel_rpm == 0.0 and p.top_spin_rate_dps == 0.0
    with pytest.raises(prof.ProfileError, match=r"max_wheel_rpm = -1.0: must be in "
                                                r"\[0.0, 10000.0\] rpm"):
        p.replace(encoders={"max_wheel_rpm": -1.0})

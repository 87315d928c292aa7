import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from yawkit.host.spec import profile as profile_mod  # noqa: E402


@pytest.fixture(scope="session")
def profile():
    return profile_mod.default()


@pytest.fixture(scope="session")
def profile_toml(profile, tmp_path_factory):
    """The tests' profile (the simulator's reference kit, which the virtual kit's firmware
    is built from) as a file, for commands whose default profile is kit.toml."""
    path = tmp_path_factory.mktemp("profile") / "reference.toml"
    path.write_text(profile.to_toml())
    return path


# The virtual kit and the firmware, built once per test session. .ci/run installs
# simavr and avr-gcc, so a failure to build is a failure, not a skip.
@pytest.fixture(scope="session")
def build_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("kit_build")


@pytest.fixture(scope="session")
def harness(build_dir):
    from yawkit.codegen import virtual_kit

    return virtual_kit.build_harness(build_dir)


@pytest.fixture(scope="session")
def firmware_build(profile, build_dir, harness):
    from yawkit.codegen import build

    return build.build_firmware(profile, build_dir / "firmware")


# zaru's firmware: the fault and timing tests of the firmware's own machinery (bus faults,
# gaps, resets, the loop budget) were written against its cycle budget, a 5 % tick, and
# keep it; the packaged method (gyro-odometry) runs the same machinery with a core that
# misses that budget (its figures and targets: benchmarks/firmware.py, odo_avr.py), and
# its own runs in the virtual kit are tests/test_end_to_end.py's and test_odo_kit.py's.
@pytest.fixture(scope="session")
def zaru_profile():
    return profile_mod.default().with_method("zaru")


@pytest.fixture(scope="session")
def zaru_firmware_build(zaru_profile, build_dir, harness):
    from yawkit.codegen import build

    return build.build_firmware(zaru_profile, build_dir / "firmware_zaru")

"""Module fixtures for the firmware's fault and timing tests that keep zaru's firmware, whose
5 % cycle budget and 29-byte frames they were written against (conftest.py, zaru_profile):
`from zaru_kit import firmware_build, profile, profile_toml` in such a module makes its
`profile`, `firmware_build` and `profile_toml` zaru's."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def profile(zaru_profile):
    return zaru_profile


@pytest.fixture(scope="module")
def firmware_build(zaru_firmware_build):
    return zaru_firmware_build


@pytest.fixture(scope="module")
def profile_toml(profile, tmp_path_factory):
    path = tmp_path_factory.mktemp("profile") / "zaru.toml"
    path.write_text(profile.to_toml())
    return path

"""The packaged method's firmware (gyro-odometry) in the virtual kit through faults: every
frame carries the heading's sigma and replays bit for bit, a bus glitch included. A gap's
periods are stepped as a span when the loop budget has room for them (codegen/loop_budget
span_max), else dropped and counted, as the firmware says (docs/firmware.md)."""
from __future__ import annotations

import numpy as np
from test_gap_span import GLITCH_AT, spin_log

from yawkit.codegen import loop_budget as lb
from yawkit.codegen import virtual_kit as vk
from yawkit.host.kit import frames as fr
from yawkit.host.kit import replay as rp


def test_a_bus_glitch_in_a_spin_replays_bit_for_bit_with_the_sigma(firmware_build, harness,
                                                                   profile):
    assert profile.filter.method == "gyro-odometry"
    log = spin_log(profile)
    ticks = 2
    r = vk.run(firmware_build.elf, log, profile=profile, harness=harness,
               faults=[vk.Absent(GLITCH_AT, GLITCH_AT + ticks, by_sample=True,
                                 keep_state=True)])
    assert not r.crashed and r.measurements["mcu_resets"] == 0
    frames = [f for f in fr.decode_frames(r.uart) if isinstance(f, fr.SampleFrame)]
    assert [f.seq for f in frames] == list(range(len(log)))
    assert all(f.yaw_sd_q16 is not None for f in frames)
    assert all(not f.has_sample for f in frames[GLITCH_AT:GLITCH_AT + ticks])
    res = rp.replay(frames, profile)
    assert res.identical, res.summary()
    # the spin's samples over the glitch: stepped as one span, or lost and counted (the
    # glitched ticks' and the one whose read empties the FIFO of their samples)
    covered = lb.span_max(profile) > ticks
    step = frames[GLITCH_AT + ticks]
    assert step.span == (ticks + 1 if covered else 1)
    assert res.lost_periods == (0 if covered else ticks + 1)
    sd = np.array([f.yaw_sd_q16 for f in frames[-50:]])
    assert np.all(sd > 0)                       # the spin's scale share of the sigma

"""When "the wheels move", as the firmware decides it before a command that changes the
kit's state (docs/firmware.md, "Commands while driving").

The firmware refuses reset-yaw and recalibrate while the wheels move, unless the command
carries the force flag (`frames.CMD_FORCE`). The rule, on the encoder increments of each
tick (the d_left / d_right every sample frame carries, NO_SAMPLE frames included):

- each wheel's *net* count since the wheels last moved is kept; a wheel **moves** in a
  tick when its increment alone is 2 counts or more either way, or its net count reaches
  +-2; then both net counts start again from 0. One count back and forth (an encoder
  resting on an edge) never is a move; a creep of two counts is;
- the wheels **are moving** until `still_ticks(sample_hz)` ticks (`STILL_S`, 0.5 s) have
  passed without a move, and from a reset until that many ticks have passed: a kit that
  restarted on a driving robot knows nothing yet. The BOOT frame's tick does not count
  (after a reset that kept the filter's state that frame repeats the last step's
  increments, not its own), so the first tick that can end the wait is the one after it.

`Motion` is that rule in Python, fed the frames in order, so that `yawkit verify` can
check a refusal against the counts the recording holds.
"""
from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

STILL_S = 0.5           # the wheels are still after this long without a move [s]
MOVE_COUNTS = 2         # a net count this large (either way) is a move [counts]
STILL_TICKS_MAX = 255   # the firmware's counter is a uint8


def still_ticks(sample_hz: int) -> int:
    """Ticks without a move after which the wheels are still (KIT_STILL_TICKS)."""
    return max(2, min(STILL_TICKS_MAX, math.ceil(STILL_S * sample_hz - 1e-9)))


class Motion:
    """The firmware's motion state (main.c motion_update), tick by tick.

    update(d_left, d_right) after each tick's increments, boot() at a BOOT frame; `moving`
    is what a command handled in that tick finds. `known` is False when frames were lost
    (lost(): their counts are missing) until a tick whose increment alone is a move, or
    the next BOOT frame."""

    def __init__(self, sample_hz: int) -> None:
        self.window = still_ticks(sample_hz)
        self.still = 0          # ticks since the last move, saturating at `window`
        self.net = [0, 0]       # left, right: net counts since the last move
        self.known = False

    @property
    def moving(self) -> bool:
        return self.still < self.window

    def boot(self) -> None:
        self.still = 0
        self.net = [0, 0]
        self.known = True

    def lost(self) -> None:
        self.known = False

    def update(self, d_left: int, d_right: int) -> None:
        moved = False
        alone = False
        for side, d in enumerate((d_left, d_right)):
            if abs(d) >= MOVE_COUNTS:
                moved = alone = True
                continue
            n = self.net[side] + d
            if abs(n) >= MOVE_COUNTS:
                moved = True
            else:
                self.net[side] = n
        if moved:
            self.still = 0
            self.net = [0, 0]
            self.known = self.known or alone
        elif self.still < self.window:
            self.still += 1


__all__ = ["MOVE_COUNTS", "Motion", "STILL_S", "still_ticks"]


def moving_after(frames: Iterable[Any], sample_hz: int) -> list[bool]:
    """After each sample frame (anything with kit_flags, d_left, d_right), whether the
    wheels move by the kit's rule; a BOOT frame restarts it and its counts are not
    counted (no frame lost in between: for a stream with gaps see verify's use of lost())."""
    from yawkit.host.kit import frames as fr

    motion = Motion(sample_hz)
    out = []
    for f in frames:
        if f.kit_flags & fr.KIT_BOOT:
            motion.boot()
        else:
            motion.update(f.d_left, f.d_right)
        out.append(motion.moving)
    return out

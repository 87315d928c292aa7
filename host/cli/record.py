"""`yawkit record`: a kit's sample frames to a log CSV (plus the raw bytes), written as
they come (host/kit/recorder.py), ended by --duration, Ctrl-C / SIGTERM / SIGHUP, the port
going away or a failed write, each with everything received so far on disk and a summary."""
from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from types import FrameType
from typing import Any, TextIO

from yawkit.host import ros2
from yawkit.host.cli import common, export
from yawkit.host.cli.errors import CliError, OutputError
from yawkit.host.exitcodes import FAILED, OK, PORT_CLOSED, WRITE_FAILED
from yawkit.host.kit import frames as fr
from yawkit.host.kit import link as link_mod
from yawkit.host.kit.clock import (
    BLOCK_S,
    MIN_BLOCKS,
    MIN_SPAN_S,
    ClockTooShort,
    ClockTracker,
    clock_report,
)
from yawkit.host.kit.recorder import Recorder, RecordError

RECORD_HELP = """\
Record the sample frames to a log CSV (host/logio.py format: t, gyro_z, enc_left,
enc_right, temp) with the kit's outputs as extra columns (seq, kit_flags, yaw_bam,
bias_q, manoeuvre, filter_flags, yaw_deg, span; yaw_sd_q16, the heading's sigma, when
the frames carry it: gyro-odometry). t = seq / sample_hz, unwrapped (monotonic
across the seq wrap and kit restarts); enc_* = the frames' increments summed from 0.
Every sample frame is a row, NO_SAMPLE ones too (kit_flags tells). A lost frame has
no row: t jumps there, and yawkit.host.logio.read reports the gap unless --allow-gaps.
Written as it comes: Ctrl-C, SIGTERM, SIGHUP (the terminal or the ssh session went
away), the port going away or a full disk end the recording with everything received
so far in the files, and a summary paragraph.
--until-closed: the port closing is the expected end of the recording (exit 0), as
for the virtual kit, which closes its port at the end of its simulated run."""

STATUS_EVERY_TTY_S = 0.5
STATUS_EVERY_S = 10.0        # not a terminal: a line every so often, not a flood
FLUSH_EVERY_S = 0.2


def _status(rec: Recorder, link: link_mod.Link, wall: float) -> str:
    st = link.stats()
    yaw = f"  yaw {link.last_sample.yaw_deg:+.2f} deg" if link.last_sample else ""
    seq = "-" if rec.last_seq is None else rec.last_seq
    return (f"recording {wall:6.1f} s  {rec.rows} frames  seq {seq}  lost {st['lost_frames']}"
            f"  CRC errors {st['crc_errors']}{yaw}")


def _summary(rec: Recorder, link: link_mod.Link, wall: float, ended: str, csv_path: str,
             raw_path: str | None, rows_on_disk: int, failed: bool = False) -> str:
    st = link.stats()
    parts = []
    if rec.rows:
        parts.append(f"Recorded {rec.rows} sample frames"
                     + (f" ({rec.no_sample_rows} of them NO_SAMPLE)" if rec.no_sample_rows
                        else "")
                     + f" from {link.name} in {wall:.1f} s: {rec.kit_seconds:.2f} s of kit "
                     f"time, seq {rec.first_seq} to {rec.last_seq}.")
    elif failed:
        parts.append("No sample frame recorded.")
    else:
        parts.append(link.explain(f"no sample frame recorded in {wall:.1f} s") + ".")
    parts.append(f"Lost frames {st['lost_frames']}, CRC errors {st['crc_errors']}, bytes "
                 f"skipped {st['bytes_skipped']} (of {st['bytes_received']} received)"
                 + (f", kit restarts {rec.clock.restarts}" if rec.clock.restarts else "")
                 + ".")
    files = f"{csv_path} holds {rows_on_disk} rows"
    if raw_path:
        files += f", {raw_path} {rec.raw.size if rec.raw else 0} bytes"
    parts.append(files + ".")
    if rec.clock.missing:
        gaps = f"{rec.clock.gaps} gap" + ("s" if rec.clock.gaps > 1 else "")
        parts.append(f"{rec.clock.missing} samples are missing in {gaps} of seq (lost "
                     "frames or loop overruns): they cannot be invented, so t jumps "
                     "there and yawkit.host.logio.read (yawkit evaluate / report / verify) "
                     "refuses the file unless --allow-gaps is given.")
    if rec.clock.restarts:
        parts.append("After a kit restart t goes on one period after the last row (seq "
                     "starts again at 0, kit_flags has BOOT).")
    parts.append(f"Ended: {ended}.")
    return textwrap.fill(" ".join(parts), width=88)


def clock_line(tracker: ClockTracker, frames: int, kit_s: float, host_s: float,
               profile: object | None = None) -> str:
    """The kit-clock line of the summary. Without an estimate it says the run's length in
    both clocks: the fit needs MIN_SPAN_S of host time, and a sped-up virtual kit sends
    many kit seconds in few host seconds."""
    try:
        tracker.estimate()
    except ClockTooShort:
        text = (f"Kit clock: no estimate ({frames} frames, {kit_s:.0f} s of kit time "
                f"received over {host_s:.0f} s of host time: the fit needs at least "
                f"{MIN_SPAN_S:g} s of host time ({MIN_BLOCKS} blocks of {BLOCK_S:g} s) from "
                "one boot of the kit")
        if host_s > 0 and kit_s > 2.0 * host_s:
            text += (f"; the kit ran {kit_s / host_s:.0f}x faster than the host's clock (a "
                     "virtual kit sped up): its clock cannot be measured so")
        return text + ")."
    return clock_report(tracker, profile)


@contextlib.contextmanager
def hangup_stops(stop: common.StopFlag) -> Iterator[None]:
    """While in force, SIGHUP (the terminal hung up, the ssh session ended) sets `stop` as
    SIGINT and SIGTERM do, so the loop ends in order instead of the process dying with
    its summary unsaid. A SIGHUP already ignored (nohup) stays ignored; main thread only."""
    hup = getattr(signal, "SIGHUP", None)
    if hup is None or threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(hup) is signal.SIG_IGN:
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        stop.signal = signum

    old = signal.signal(hup, handler)
    try:
        yield
    finally:
        signal.signal(hup, old)


def stop_name(stop: common.StopFlag) -> str:
    """The signal that stopped the loop, as the user knows it."""
    if stop.signal == getattr(signal, "SIGHUP", None):
        return "SIGHUP"
    return stop.name


def say(text: str, stream: TextIO) -> None:
    """Print to a stream that may be gone (a terminal that hung up): then drop it, so that
    Python's own flush at exit does not fail too. The files are complete either way."""
    try:
        print(text, file=stream, flush=True)
    except OSError:
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), stream.fileno())
        except (OSError, ValueError):
            pass


def notice(text: str, tty: bool) -> None:
    """A line on stderr between the status lines (a BOOT frame, an encoder event)."""
    say(("\r\x1b[2K" if tty else "") + f"yawkit record: {text}", sys.stderr)


def _write_failed(exc: OSError, path: str) -> str:
    return f"writing {exc.filename or path} failed: {exc.strerror or exc}"


def cmd_record(args: argparse.Namespace) -> int:
    prof = common.load_profile(args)
    if args.bag:                                         # before the port: fail fast
        ros2.need("mcap.writer", "--bag")
        for other, name in ((args.output, "-o"), (args.raw, "--raw")):
            if other and export.same_file(args.bag, other):
                raise CliError(f"--bag {args.bag}: the same file as {name}; give another "
                               "(RUN.mcap)")
    link = common.open_link(args, prof)
    try:
        rec = Recorder(args.output, prof.kit.sample_hz, args.raw, host_times=True)
    except OSError as exc:
        link.close()
        raise OutputError.from_os_error(exc, args.output) from None
    bag: ros2.BagWriter | None = None
    if args.bag:
        try:
            bag = ros2.BagWriter(args.bag, prof)
        except OSError as exc:
            link.close()
            rec.close()
            raise OutputError.from_os_error(exc, args.bag) from None
    tty = sys.stderr.isatty()
    status_every = STATUS_EVERY_TTY_S if tty else STATUS_EVERY_S
    start = time.monotonic()
    end = None if args.duration is None else start + args.duration
    next_status = start + (status_every if tty else 0.0)
    next_flush = start
    code, ended = OK, ""
    print(f"yawkit record: {link.name} -> {args.output}"
          + (f" + {args.raw}" if args.raw else "")
          + (f" + {args.bag}" if args.bag else "")
          + (f" for {args.duration:g} s" if args.duration is not None else "")
          + (" until the port closes" if args.until_closed else "")
          + " (Ctrl-C to stop)", file=sys.stderr, flush=True)
    with common.StopFlag() as stop, hangup_stops(stop), link:
        try:
            rec.flush()                 # the header, at once where it is known (else at
            #                             the first frame: whether the frames carry a sigma)
            while True:
                now = time.monotonic()
                if stop:
                    ended = f"stopped by {stop_name(stop)}"
                    break
                if end is not None and now >= end:
                    ended = f"--duration {args.duration:g} s over"
                    break
                try:
                    data = link.read_bytes()
                except link_mod.PortClosed as exc:
                    if args.until_closed:
                        ended = (f"the port {link.name} closed at the end of the run "
                                 "(--until-closed)")
                    else:
                        code, ended = PORT_CLOSED, str(exc)
                    break
                rec.add_bytes(data)
                arrived = time.monotonic() - start         # host_s: the kit's clock
                for f in link.feed(data):
                    if isinstance(f, fr.SampleFrame):
                        if f.kit_flags & fr.KIT_BOOT:
                            notice(link_mod.boot_notice(f, rec.rows, prof, args.no_reset),
                                   tty)
                        rec.add(f, arrived)
                        if bag is not None:
                            bag.add(ros2.sample_of_frame(f, rec.last_ticks / rec.hz,
                                                         rec.enc_left, rec.enc_right))
                    elif isinstance(f, fr.ReplyFrame):
                        text = link_mod.event_notice(f)
                        if text:
                            notice(text, tty)
                if now >= next_flush:
                    rec.flush()
                    next_flush = now + FLUSH_EVERY_S
                if now >= next_status:
                    line = _status(rec, link, now - start)
                    try:
                        sys.stderr.write(("\r\x1b[2K" + line) if tty else line + "\n")
                        sys.stderr.flush()
                    except OSError:                    # the terminal went away: go on
                        status_every = float("inf")
                    next_status = now + status_every
            rec.flush()
        except OSError as exc:
            code, ended = WRITE_FAILED, _write_failed(exc, args.output)
        except RecordError as exc:              # the frames' format changed (firmware)
            code, ended = FAILED, f"stopped at a frame the CSV cannot hold: {exc}"
            try:
                rec.flush()
            except OSError as write_exc:
                code, ended = WRITE_FAILED, _write_failed(write_exc, args.output)
        except KeyboardInterrupt:                              # a second Ctrl-C
            ended = "stopped by Ctrl-C"
            try:
                rec.flush()
            except OSError as exc:
                code, ended = WRITE_FAILED, _write_failed(exc, args.output)
    wall = time.monotonic() - start
    rec.close()
    if bag is not None:
        try:
            bag.close()
        except OSError as exc:
            if code != WRITE_FAILED:
                code, ended = WRITE_FAILED, _write_failed(exc, args.bag)
    if tty:
        say("", sys.stderr)
    say(_summary(rec, link, wall, ended, args.output, args.raw, rec.rows_on_disk(),
                 failed=code == WRITE_FAILED), sys.stdout)
    say(clock_line(rec.clock_fit, rec.rows, rec.kit_seconds, wall, prof), sys.stdout)
    if bag is not None:
        say(f"ROS 2 bag {bag.summary()}.", sys.stdout)
    if code == OK and rec.rows == 0:
        code = FAILED
    if code == PORT_CLOSED or (code == FAILED and rec.rows):
        say(f"yawkit record: {ended}", sys.stderr)
    return code


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "record", help="record a kit's telemetry to a log CSV",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=RECORD_HELP, epilog=common.EXIT_STATUS_HELP)
    common.add_port_args(p)
    common.add_no_reset_arg(p)
    p.add_argument("-o", "--output", required=True, metavar="RUN.csv")
    p.add_argument("--raw", metavar="RUN.bin", help="also keep every byte received")
    p.add_argument("--bag", metavar="RUN.mcap",
                   help="also write the samples as ROS 2 messages to an MCAP file (the kit's "
                        "yaw, odometry, raw inputs; for ros2 bag play and Foxglove; "
                        "docs/host_tools.md, \"ROS 2 and Foxglove\")")
    p.add_argument("--duration", type=common.positive, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C or the port goes away)")
    p.add_argument("--until-closed", action="store_true",
                   help="the port closing is the expected end (exit 0, not 3), e.g. the "
                        "virtual kit at the end of its run")
    p.set_defaults(func=cmd_record)

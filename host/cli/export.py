"""`yawkit export LOG.csv --bag RUN.mcap`: a log as ROS 2 messages in an MCAP bag
(host/ros2.py), for `ros2 bag play` and Foxglove."""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import sys
import warnings
from typing import Any

import numpy as np

from yawkit.host import logio, ros2
from yawkit.host.cli import common as cli_common
from yawkit.host.cli.errors import CliError, OutputError
from yawkit.host.exitcodes import BAD_INPUT, OK, WRITE_FAILED
from yawkit.host.kit import frames as fr
from yawkit.host.logio import Log, LogError

KIT = "kit"

EXPORT_HELP = f"""\
Write a log as ROS 2 messages to an MCAP file (readable by `ros2 bag play` and
Foxglove): {ros2.IMU_TOPIC} (sensor_msgs/msg/Imu: the yaw as orientation about z,
its variance where the method gives a sigma, the gyro's rate), {ros2.ODOM_TOPIC}
(nav_msgs/msg/Odometry: dead reckoning from the wheel ticks and the profile's
geometry) and {ros2.RAW_TOPIC} (sensor_msgs/msg/JointState: the raw inputs by name).
Stamps: the log's t. docs/host_tools.md, "ROS 2 and Foxglove"."""


def yaw_of(log: Log, prof: Any, method: str | None) -> tuple[str, np.ndarray, np.ndarray | None]:
    """(method, yaw [deg] per row, its sigma [deg] or None): the kit's own yaw_deg column
    by default where the log has one (a recording; its sigma from the column yaw_sd_q16
    where the kit sent one), else the profile's [filter] method."""
    from yawkit.host.compare import evaluate

    if method is None:
        method = KIT if {"yaw_bam", "yaw_deg"} & set(log.extra) else prof.filter.method
    if method == KIT:
        sd_q16 = log.extra.get("yaw_sd_q16")      # the kit's sigma [deg / 2^16]
        kit_sd = None if sd_q16 is None else np.asarray(sd_q16, dtype=float) / 65536.0
        if "yaw_bam" in log.extra:                 # exact (yaw_deg has 6 decimals)
            return KIT, ros2.bam_to_deg(log.extra["yaw_bam"]), kit_sd
        if "yaw_deg" not in log.extra:
            raise LogError(f"{log.source}: --method kit needs the column yaw_deg (a log "
                           "written by yawkit record); give --method NAME to compute one")
        return KIT, np.asarray(log.extra["yaw_deg"], dtype=float), kit_sd
    if method not in evaluate.METHODS:
        raise CliError(f"--method {method!r}: expected {KIT} or one of "
                       + ", ".join(evaluate.METHODS))
    # A kit recording's NO_SAMPLE rows (the sensor was not read) are no samples to a
    # method, as to the kit's filter: it runs on the others (their rows' Imu messages).
    stepped = _stepped(log)
    run_on = log if stepped is None else _rows(log, stepped)
    cli_common.check_log_length(run_on, prof)
    estimate = evaluate.run_methods(run_on, prof, (method,))[method]
    sd = estimate.extra.get("yaw_sd_deg")
    yaw = _spread(np.asarray(estimate.yaw_deg, dtype=float), stepped)
    return method, yaw, None if sd is None else _spread(np.asarray(sd, dtype=float), stepped)


def _stepped(log: Log) -> np.ndarray | None:
    """Which rows the kit's filter stepped on (not NO_SAMPLE), or None: every row."""
    flags = log.extra.get("kit_flags")
    if flags is None:
        return None
    stepped = (np.asarray(flags, dtype=np.int64) & fr.KIT_NO_SAMPLE) == 0
    return None if stepped.all() else stepped


def _rows(log: Log, keep: np.ndarray) -> Log:
    """The log's rows where keep is true."""
    def cut(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else a[keep]

    return dataclasses.replace(
        log, t=log.t[keep], gyro_z=log.gyro_z[keep], enc_left=log.enc_left[keep],
        enc_right=log.enc_right[keep], temp=cut(log.temp), yaw_true=cut(log.yaw_true),
        extra={k: v[keep] for k, v in log.extra.items()}, lines=cut(log.lines))


def _spread(values: np.ndarray, stepped: np.ndarray | None) -> np.ndarray:
    """Values of the stepped rows back onto every row (NaN on the others)."""
    if stepped is None:
        return values
    out = np.full(len(stepped), np.nan)
    out[stepped] = values
    return out


def read_log(path: str, prof: Any, allow_gaps: bool) -> Log:
    """Every row of the log (NO_SAMPLE ones too: their wheel ticks and raw values go to
    the bag), gaps reported as warnings where allowed."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", logio.GapWarning)
        log = logio.read(path, sample_hz=prof.kit.sample_hz, allow_gaps=allow_gaps)
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    return log


def same_file(a: str, b: str) -> bool:
    """a and b name one file (which need not exist yet)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


def cmd_export(args: argparse.Namespace) -> int:
    from yawkit.host.cli import main as cli_main  # the profile as evaluate finds it

    ros2.need("mcap.writer", "--bag")                    # before reading: fail fast
    if same_file(args.bag, args.log):
        raise CliError(f"--bag {args.bag}: that is the log being exported; give another "
                       "file (RUN.mcap)")
    prof = cli_main._log_profile(args)
    log = read_log(args.log, prof, args.allow_gaps)
    method, yaw, sd = yaw_of(log, prof, args.method)
    flags = log.extra.get("kit_flags")
    try:
        bag = ros2.BagWriter(args.bag, prof)
    except OSError as exc:
        raise OutputError.from_os_error(exc, args.bag) from None
    try:
        try:
            for sample in ros2.samples_of_log(log, yaw, sd, flags):
                bag.add(sample)
        except BaseException:          # a write failed, Ctrl-C: what was written, indexed
            with contextlib.suppress(OSError):
                bag.close()
            raise
        bag.close()
    except OSError as exc:
        raise OutputError.from_os_error(exc, args.bag) from None
    print(f"wrote {bag.summary()} (yaw: {method}"
          + (", with its sigma" if sd is not None else ", covariance unknown") + ")")
    return OK


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "export", help="a log as ROS 2 messages in an MCAP bag",
        formatter_class=argparse.RawDescriptionHelpFormatter, description=EXPORT_HELP,
        epilog=f"exit status: {OK} done; {BAD_INPUT} bad input (arguments, profile, log; "
               f"the message names it) or a package missing; {WRITE_FAILED} the bag could "
               "not be written")
    p.add_argument("log", metavar="LOG.csv")
    p.add_argument("--bag", required=True, metavar="RUN.mcap", help="the MCAP file to write")
    p.add_argument("--method", metavar="NAME",
                   help=f"the yaw in {ros2.IMU_TOPIC}: {KIT} (the kit's own, the log's yaw_bam "
                        "or yaw_deg column: the default for a recording) or a method of yawkit evaluate (default "
                        "otherwise: the profile's [filter] method); gyro-odometry gives a "
                        "sigma, the others leave the covariance unknown")
    p.add_argument("--profile", metavar="KIT.TOML",
                   help="default: LOG.kit.toml beside the log if it exists, else the "
                        "packaged kit.toml")
    p.add_argument("--allow-gaps", action="store_true",
                   help="accept missing samples (a warning counts them)")
    p.set_defaults(func=cmd_export)


__all__ = ["KIT", "cmd_export", "read_log", "register", "same_file", "yaw_of"]

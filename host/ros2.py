"""ROS 2 messages of a kit's samples, for a bag (MCAP, `record --bag`, `export --bag`) and
for the live Foxglove view (`monitor --foxglove`, host/foxglove_live.py).

Three topics, each a standard ROS 2 type so that `ros2 bag play` publishes all of them
and Foxglove decodes them from the definitions the file carries (schema encoding ros2msg,
message encoding cdr):

- /yawkit/imu, sensor_msgs/msg/Imu: the yaw as the orientation (a rotation about z, roll
  and pitch 0: the kit measures only yaw), orientation_covariance[8] the yaw's variance
  [rad^2] where the method gives a sigma (then [0] and [4], roll and pitch, are
  UNMEASURED_VARIANCE), all zeros where it does not (the message's "covariance unknown");
  angular_velocity.z the gyro's rate [rad/s] (gyro.sign and the sensitivity applied, no
  bias removed); no acceleration (linear_acceleration_covariance[0] = -1, the message's
  "no estimate"). Only samples the filter stepped on (not NO_SAMPLE rows).
- /yawkit/odom, nav_msgs/msg/Odometry: dead reckoning from the wheel ticks alone and the
  profile's geometry (tick length, wheelbase, encoder signs), from (0, 0, heading 0) at
  the first sample; twist = the sample's increments over one period. Covariances zero
  (unknown). Every sample.
- /yawkit/raw, sensor_msgs/msg/JointState used as a table of named numbers: name =
  RAW_NAMES, position = the log's values (gyro_z and temp in raw LSB, enc_left and
  enc_right cumulative ticks, kit_flags), velocity and effort empty. Every sample.

Header stamps and the bag's log times are the log's t (kit time, seq / sample_hz, from
0) to the microsecond. Frames: IMU_FRAME, ODOM_FRAME -> BASE_FRAME.
"""
from __future__ import annotations

import math
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from yawkit.host.kit import frames as fr
from yawkit.host.spec.profile import Profile

IMU_TOPIC = "/yawkit/imu"
ODOM_TOPIC = "/yawkit/odom"
RAW_TOPIC = "/yawkit/raw"
IMU_FRAME = "imu_link"
ODOM_FRAME = "odom"
BASE_FRAME = "base_link"
RAW_NAMES = ("gyro_z", "temp", "enc_left", "enc_right", "kit_flags")
# roll and pitch beside a known yaw variance: not measured (the kit assumes level ground)
UNMEASURED_VARIANCE = 1e6          # [rad^2]

# The ROS 2 interface definitions (the fields of the .msg files of common_interfaces and
# rcl_interfaces), as rosbag2 stores them: the type, then each type it uses after a line
# of '=' and "MSG: package/Name".
_FIELDS = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
    "geometry_msgs/PoseWithCovariance": "geometry_msgs/Pose pose\nfloat64[36] covariance",
    "geometry_msgs/Twist": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular",
    "geometry_msgs/TwistWithCovariance": "geometry_msgs/Twist twist\nfloat64[36] covariance",
    "sensor_msgs/Imu": "std_msgs/Header header\n"
                       "geometry_msgs/Quaternion orientation\n"
                       "float64[9] orientation_covariance\n"
                       "geometry_msgs/Vector3 angular_velocity\n"
                       "float64[9] angular_velocity_covariance\n"
                       "geometry_msgs/Vector3 linear_acceleration\n"
                       "float64[9] linear_acceleration_covariance",
    "nav_msgs/Odometry": "std_msgs/Header header\n"
                         "string child_frame_id\n"
                         "geometry_msgs/PoseWithCovariance pose\n"
                         "geometry_msgs/TwistWithCovariance twist",
    "sensor_msgs/JointState": "std_msgs/Header header\n"
                              "string[] name\n"
                              "float64[] position\n"
                              "float64[] velocity\n"
                              "float64[] effort",
}
_SEPARATOR = "=" * 80


def _used(name: str, seen: list[str]) -> None:
    """The types `name` uses, depth first, each once."""
    for line in _FIELDS[name].splitlines():
        kind = line.split()[0].split("[")[0]
        if "/" in kind and kind not in seen:
            seen.append(kind)
            _used(kind, seen)


def msgdef(datatype: str) -> str:
    """The ros2msg schema text of e.g. "sensor_msgs/msg/Imu"."""
    package, _, name = datatype.partition("/msg/")
    short = f"{package}/{name}"
    if short not in _FIELDS:
        raise KeyError(f"no definition of {datatype}")
    deps: list[str] = []
    _used(short, deps)
    parts = [_FIELDS[short]] + [f"{_SEPARATOR}\nMSG: {d}\n{_FIELDS[d]}" for d in deps]
    return "\n".join(parts) + "\n"


IMU_TYPE = "sensor_msgs/msg/Imu"
ODOM_TYPE = "nav_msgs/msg/Odometry"
RAW_TYPE = "sensor_msgs/msg/JointState"
TOPICS = ((IMU_TOPIC, IMU_TYPE), (ODOM_TOPIC, ODOM_TYPE), (RAW_TOPIC, RAW_TYPE))


def stamp_ns(t_s: float) -> int:
    """A log's t [s] as integer nanoseconds, to the microsecond (the CSV's 6 decimals)."""
    return int(round(t_s * 1e6)) * 1000


@dataclass(frozen=True)
class Sample:
    """One row of a log as the messages need it."""
    t_s: float
    gyro_z: int
    temp: int
    enc_left: int             # cumulative ticks
    enc_right: int
    kit_flags: int
    has_sample: bool          # the filter stepped (not a NO_SAMPLE row): an Imu message
    yaw_deg: float
    yaw_sd_deg: float | None = None


# --------------------------------------------------------------------------- CDR
#
# A ROS 2 message on the wire and in a bag is little-endian CDR (XCDR1): a 4-byte
# encapsulation header, then the fields in order, each aligned to its own size counted
# from after that header; a string is a uint32 length (with its NUL) and the bytes; a
# sequence a uint32 count and the elements; fixed arrays have no count. The three
# messages here have fixed frame ids and names, so after the stamp every byte but the
# float64 values is the same in every message: each is built once (_Layout), and a
# message is the stamp and one struct.pack of its values.

class _Cdr:
    """A CDR message being laid out."""

    def __init__(self) -> None:
        self.b = bytearray(b"\x00\x01\x00\x00")       # CDR_LE, no options

    def align(self, n: int) -> None:
        self.b += bytes(-(len(self.b) - 4) % n)

    def u32(self, value: int) -> None:
        self.align(4)
        self.b += struct.pack("<I", value)

    def string(self, text: str) -> None:
        data = text.encode() + b"\x00"
        self.u32(len(data))
        self.b += data


@dataclass(frozen=True)
class _Layout:
    """A message of one type: header, stamp, the constant bytes, n float64 values, the
    constant bytes after them."""
    middle: bytes
    values: struct.Struct
    tail: bytes

    def encode(self, ns: int, values: tuple[float, ...] | list[float]) -> bytes:
        return (b"\x00\x01\x00\x00" + _TIME.pack(ns // 1_000_000_000, ns % 1_000_000_000)
                + self.middle + self.values.pack(*values) + self.tail)


_TIME = struct.Struct("<iI")        # builtin_interfaces/Time: int32 sec, uint32 nanosec


def _layout(strings: list[str], sequence: list[str] | None, n_values: int,
            counts_after: int = 0) -> _Layout:
    """Header(stamp, frame_id = strings[0]), more strings, a string sequence, a float64
    count if counts_after (the values are a sequence), the values, then counts_after - 1
    empty sequences."""
    c = _Cdr()
    c.b += bytes(_TIME.size)
    for text in strings:
        c.string(text)
    if sequence is not None:
        c.u32(len(sequence))
        for text in sequence:
            c.string(text)
    if counts_after:
        c.u32(n_values)
    c.align(8)
    middle = bytes(c.b[4 + _TIME.size:])
    tail = struct.pack("<I", 0) * max(0, counts_after - 1)      # 8-aligned: no padding
    return _Layout(middle, struct.Struct(f"<{n_values}d"), tail)


# Imu: orientation (x, y, z, w), orientation_covariance[9], angular_velocity (x, y, z),
# angular_velocity_covariance[9], linear_acceleration (x, y, z), its covariance[9]
# Odometry: child_frame_id, pose (position x, y, z, orientation x, y, z, w, covariance[36]),
# twist (linear x, y, z, angular x, y, z, covariance[36])
# JointState: name[], position[] (the values), velocity[] and effort[] empty
LAYOUTS = {IMU_TYPE: _layout([IMU_FRAME], None, 37),
           ODOM_TYPE: _layout([ODOM_FRAME, BASE_FRAME], None, 85),
           RAW_TYPE: _layout([BASE_FRAME], list(RAW_NAMES), len(RAW_NAMES), counts_after=3)}

_ZEROS_9 = (0.0,) * 9
_ZEROS_36 = (0.0,) * 36
_NO_ESTIMATE_9 = (-1.0,) + (0.0,) * 8


class Messages:
    """Samples -> (topic, datatype, CDR bytes, log time [ns]), with the odometry's state
    (dead reckoning from the first sample's counts on)."""

    def __init__(self, profile: Profile):
        self.rad_per_lsb = math.radians(profile.gyro.sign / profile.sensitivity_lsb_per_dps)
        self.tick_m = profile.tick_length_m
        self.wheelbase_m = profile.encoders.wheelbase_m
        self.signs = (profile.encoders.left_sign, profile.encoders.right_sign)
        self.period_s = profile.sample_period_s
        self.origin: tuple[int, int] | None = None
        self.last = (0, 0)
        self.x = self.y = 0.0

    def odometry(self, enc_left: int, enc_right: int) -> tuple[float, ...]:
        if self.origin is None:
            self.origin = self.last = (enc_left, enc_right)
        d_left = self.signs[0] * (enc_left - self.last[0])
        d_right = self.signs[1] * (enc_right - self.last[1])
        self.last = (enc_left, enc_right)
        # the heading from the whole tick difference since the start (no summed rounding)
        diff = (self.signs[1] * (enc_right - self.origin[1])
                - self.signs[0] * (enc_left - self.origin[0]))
        heading = diff * self.tick_m / self.wheelbase_m
        turn = (d_right - d_left) * self.tick_m / self.wheelbase_m
        step = (d_right + d_left) * self.tick_m / 2
        mid = heading - turn / 2
        self.x += step * math.cos(mid)
        self.y += step * math.sin(mid)
        return ((self.x, self.y, 0.0, 0.0, 0.0, math.sin(heading / 2), math.cos(heading / 2))
                + _ZEROS_36
                + (step / self.period_s, 0.0, 0.0, 0.0, 0.0, turn / self.period_s)
                + _ZEROS_36)

    def imu(self, s: Sample) -> tuple[float, ...]:
        if s.yaw_sd_deg is None or not math.isfinite(s.yaw_sd_deg):
            cov = _ZEROS_9                                   # covariance unknown
        else:
            cov = (UNMEASURED_VARIANCE, 0.0, 0.0, 0.0, UNMEASURED_VARIANCE, 0.0,
                   0.0, 0.0, math.radians(s.yaw_sd_deg) ** 2)
        half = math.radians(s.yaw_deg) / 2
        return ((0.0, 0.0, math.sin(half), math.cos(half)) + cov
                + (0.0, 0.0, s.gyro_z * self.rad_per_lsb) + _ZEROS_9
                + (0.0, 0.0, 0.0) + _NO_ESTIMATE_9)

    @staticmethod
    def raw(s: Sample) -> tuple[float, ...]:
        return (float(s.gyro_z), float(s.temp), float(s.enc_left), float(s.enc_right),
                float(s.kit_flags))

    def of(self, s: Sample) -> Iterator[tuple[str, str, bytes, int]]:
        ns = stamp_ns(s.t_s)
        if s.has_sample:
            yield IMU_TOPIC, IMU_TYPE, LAYOUTS[IMU_TYPE].encode(ns, self.imu(s)), ns
        yield (ODOM_TOPIC, ODOM_TYPE,
               LAYOUTS[ODOM_TYPE].encode(ns, self.odometry(s.enc_left, s.enc_right)), ns)
        yield RAW_TOPIC, RAW_TYPE, LAYOUTS[RAW_TYPE].encode(ns, self.raw(s)), ns


class MissingPackage(ValueError):
    """A Python package that --bag or --foxglove needs is not installed (exit 2, as a
    missing tool)."""


PACKAGES = {"mcap.writer": "mcap", "foxglove": "foxglove-sdk"}


def need(module: str, purpose: str) -> Any:
    """import module, or MissingPackage saying what to install for `purpose`."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        package = PACKAGES.get(module, module)
        raise MissingPackage(f"{purpose} needs the Python package {package} (pip install "
                             f"{package}, or pip install 'yawkit[ros]')") from None


class BagWriter:
    """An MCAP file of ROS 2 messages (profile ros2, as rosbag2 writes), written as
    samples come: a chunk (zstd) reaches the file every MB; close() writes the index and
    summary (an MCAP cut short before close lacks them, and readers then scan it)."""

    def __init__(self, path: str | Path, profile: Profile):
        writer_mod = need("mcap.writer", "--bag")
        self.path = Path(path)
        self.file = open(self.path, "wb")                # noqa: SIM115 (closed in close())
        self.writer = writer_mod.Writer(self.file)
        self.channels: dict[str, int] = {}
        try:
            self.writer.start(profile="ros2", library="yawkit")
            for topic, datatype in TOPICS:
                schema = self.writer.register_schema(datatype, "ros2msg",
                                                     msgdef(datatype).encode())
                self.channels[topic] = self.writer.register_channel(topic, "cdr", schema)
        except OSError as exc:
            self.file.close()
            raise OSError(exc.errno, exc.strerror, str(self.path)) from None
        self.messages = Messages(profile)
        self.counts = dict.fromkeys((topic for topic, _ in TOPICS), 0)
        self.closed = False

    def add(self, s: Sample) -> None:
        """The sample's messages (OSError naming the file if a write fails)."""
        try:
            for topic, _, msg, ns in self.messages.of(s):
                self.writer.add_message(self.channels[topic], log_time=ns, data=msg,
                                        publish_time=ns, sequence=self.counts[topic])
                self.counts[topic] += 1
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, str(self.path)) from None

    def close(self) -> None:
        """The last chunk, the index and the summary, then the file closed."""
        if self.closed:
            return
        self.closed = True
        try:
            self.writer.finish()
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, str(self.path)) from None
        finally:
            self.file.close()

    def summary(self) -> str:
        return f"{self.path}: " + ", ".join(f"{n} {topic}" for topic, n in self.counts.items())


def sample_of_frame(f: Any, t_s: float, enc_left: int, enc_right: int) -> Sample:
    """A kit's sample frame (host/kit/frames.py) at kit time t_s with the cumulative
    encoder counts so far, as the recorder writes its row (the heading's sigma where the
    frame carries it)."""
    return Sample(t_s=t_s, gyro_z=f.gyro_z, temp=f.temp, enc_left=enc_left,
                  enc_right=enc_right, kit_flags=f.kit_flags, has_sample=f.has_sample,
                  yaw_deg=f.yaw_deg, yaw_sd_deg=f.yaw_sd_deg)


def bam_to_deg(yaw_bam: np.ndarray) -> np.ndarray:
    """yaw_bam (2^32 per turn) as degrees in (-180, 180], as SampleFrame.yaw_deg."""
    bam = np.asarray(yaw_bam, dtype=np.int64) & 0xFFFFFFFF
    signed = np.where(bam >= 1 << 31, bam - (1 << 32), bam)
    deg = signed * (360.0 / (1 << 32))
    return np.where(deg == -180.0, 180.0, deg)


def samples_of_log(log: Any, yaw_deg: np.ndarray, yaw_sd_deg: np.ndarray | None,
                   kit_flags: np.ndarray | None) -> Iterator[Sample]:
    """The rows of a logio.Log with a yaw per row (and its sigma, if any)."""
    n = len(log)
    temp = log.temp if log.temp is not None else np.zeros(n, dtype=np.int64)
    flags = kit_flags if kit_flags is not None else np.zeros(n, dtype=np.int64)
    for i in range(n):
        f = int(flags[i])
        yield Sample(t_s=float(log.t[i]), gyro_z=int(log.gyro_z[i]), temp=int(temp[i]),
                     enc_left=int(log.enc_left[i]), enc_right=int(log.enc_right[i]),
                     kit_flags=f, has_sample=not f & fr.KIT_NO_SAMPLE,
                     yaw_deg=float(yaw_deg[i]),
                     yaw_sd_deg=None if yaw_sd_deg is None else float(yaw_sd_deg[i]))


__all__ = ["BASE_FRAME", "IMU_FRAME", "IMU_TOPIC", "IMU_TYPE", "LAYOUTS", "ODOM_FRAME",
           "ODOM_TOPIC", "ODOM_TYPE", "RAW_NAMES", "RAW_TOPIC", "RAW_TYPE", "TOPICS",
           "UNMEASURED_VARIANCE", "BagWriter", "Messages", "MissingPackage", "Sample",
           "bam_to_deg", "msgdef", "need", "sample_of_frame", "samples_of_log", "stamp_ns"]

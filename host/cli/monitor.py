"""`yawkit monitor`: the live view of a kit (terminal block or key=value lines), with an
optional matplotlib window (--plot) and a picture of the plot when monitor ends
(--save-plot, which needs no display)."""
from __future__ import annotations

import argparse
import os
import sys
import time
from collections import deque
from pathlib import Path
from typing import Any

from yawkit.host import foxglove_live
from yawkit.host.cli import common
from yawkit.host.cli.errors import CliError, OutputError
from yawkit.host.cli.record import hangup_stops
from yawkit.host.exitcodes import FAILED, OK, PORT_CLOSED
from yawkit.host.kit import frames as fr
from yawkit.host.kit import link as link_mod
from yawkit.host.kit.recorder import SeqClock
from yawkit.host.kit.units import Units, bam_delta_deg
from yawkit.host.spec import profile as profile_mod

MONITOR_HELP = """\
Live view of a kit: yaw (and its 1-sigma where the kit sends one: gyro-odometry),
the kit's yaw rate, the raw gyro rate, the I-controller bias, the manoeuvre, kit and filter flags and the link statistics (frames, lost,
CRC errors, bytes skipped, frame rate), refreshed a few times a second. When
stdout is not a terminal: one line of key=value pairs per refresh."""

PLOT_WINDOW_S = 60.0
PLOT_SIZE_IN = (8, 5)
PLOT_DPI = 110


class MonitorView:
    """What `monitor` shows, from the frames seen so far."""

    RATE_WINDOW_S = 0.5       # the kit's yaw rate: yaw change over this much kit time
    FPS_WINDOW_S = 2.0

    def __init__(self, prof: profile_mod.Profile, link: link_mod.Link):
        self.units = Units(prof)
        self.link = link
        self.clock = SeqClock()
        self.last: fr.SampleFrame | None = None
        self.last_ticks = 0
        self._yaw: deque[tuple[int, int]] = deque()       # (ticks, yaw_bam) of steps
        self._fps: deque[tuple[float, int]] = deque()
        self.no_sample = 0

    def add(self, frames: list[fr.Frame]) -> None:
        window = max(2, int(round(self.RATE_WINDOW_S * self.units.hz)))
        for f in frames:
            if not isinstance(f, fr.SampleFrame):
                continue
            ticks = self.clock.advance(f)
            if f.kit_flags & fr.KIT_BOOT:
                self._yaw.clear()
            self.last, self.last_ticks = f, ticks
            if f.has_sample:
                self._yaw.append((ticks, f.yaw_bam))
                while self._yaw and self._yaw[0][0] < ticks - window:
                    self._yaw.popleft()
            else:
                self.no_sample += 1

    def rate_dps(self) -> float | None:
        if len(self._yaw) < 2:
            return None
        (t0, y0), (t1, y1) = self._yaw[0], self._yaw[-1]
        return bam_delta_deg(y0, y1) * self.units.hz / (t1 - t0)

    def fps(self) -> float | None:
        now = time.monotonic()
        self._fps.append((now, self.link.samples))
        while len(self._fps) > 2 and self._fps[1][0] <= now - self.FPS_WINDOW_S:
            self._fps.popleft()
        (w0, n0), (w1, n1) = self._fps[0], self._fps[-1]
        return None if w1 - w0 < 0.2 else (n1 - n0) / (w1 - w0)

    def _values(self) -> dict[str, str]:
        st = self.link.stats()
        fps = self.fps()
        v = {"frames": str(st["frames"]), "lost": str(st["lost_frames"]),
             "crc": str(st["crc_errors"]), "skipped": str(st["bytes_skipped"]),
             "fps": "-" if fps is None else f"{fps:.1f}"}
        s = self.last
        if s is None:
            return v
        rate = self.rate_dps()
        age = time.monotonic() - (self.link.last_frame_at or time.monotonic())
        v.update({
            "seq": str(s.seq), "t": f"{self.last_ticks / self.units.hz:.2f}",
            "yaw": f"{s.yaw_deg:+.3f}", "rate": "-" if rate is None else f"{rate:+.2f}",
            "gyro": f"{self.units.gyro_dps(s):+.2f}" if s.has_sample else "-",
            # bias_q: the filter's correction on top of the start-up offset (a residual)
            "residual": f"{self.units.bias_dps(s):+.4f}",
            "manoeuvre": link_mod.manoeuvre_name(s.manoeuvre),
            "kit": link_mod.flags_text(link_mod.kit_flag_names(s.kit_flags)),
            "filter": link_mod.flags_text(link_mod.filter_flag_names(s.filter_flags)),
            "age": f"{age:.1f}"})
        if s.yaw_sd_deg is not None:        # the heading's 1-sigma, where the method has one
            v["sd"] = f"{s.yaw_sd_deg:.3f}"
        return v

    def line(self) -> str:
        """One plain-text line of key=value pairs (non-TTY output)."""
        v = self._values()
        if "seq" not in v:
            return (f"no frames yet bytes={self.link.bytes_received} skipped={v['skipped']} "
                    f"crc={v['crc']}")
        keys = ("seq", "t", "yaw", "sd", "rate", "gyro", "residual", "manoeuvre", "kit",
                "filter",
                "frames", "lost", "crc", "skipped", "fps")
        return " ".join(f"{k}={v[k]}" for k in keys if k in v)

    def block(self, title: str) -> list[str]:
        """The terminal view (TTY output)."""
        v = self._values()
        if "seq" not in v:
            return [title, f"  waiting for frames ... {self.link.bytes_received} bytes "
                    f"received, {v['skipped']} skipped, {v['crc']} CRC errors", "", "", "", ""]
        stale = float(v["age"]) > 1.0
        return [
            title,
            f"  yaw      {v['yaw']:>10} deg      seq {v['seq']:>6}   t {v['t']} s"
            + (f"   sigma {v['sd']} deg" if "sd" in v else "")
            + (f"   (no frame for {v['age']} s)" if stale else ""),
            f"  rate     {v['rate']:>10} deg/s    gyro {v['gyro']} deg/s",
            f"  residual {v['residual']:>10} deg/s    manoeuvre {v['manoeuvre']}   (bias "
            "correction beyond the start-up offset)",
            f"  flags    kit {v['kit']}   filter {v['filter']}",
            f"  link     {v['fps']} frames/s   frames {v['frames']}   lost {v['lost']}   "
            f"CRC errors {v['crc']}   skipped {v['skipped']} B"]


# --------------------------------------------------------------------------- plot

class PlotTrace:
    """The (unwrapped) yaw and the bias over kit time, the last window_s seconds: what
    the live window and the saved picture show."""

    def __init__(self, units: Units, window_s: float = PLOT_WINDOW_S):
        self.units = units
        n = int(window_s * units.hz)
        self.t: deque[float] = deque(maxlen=n)
        self.yaw: deque[float] = deque(maxlen=n)
        self.bias: deque[float] = deque(maxlen=n)
        self._unwrapped = 0.0
        self._last_bam: int | None = None
        self.clock = SeqClock()

    def add(self, frames: list[fr.Frame]) -> None:
        for f in frames:
            if not isinstance(f, fr.SampleFrame):
                continue
            ticks = self.clock.advance(f)
            if self._last_bam is None or f.kit_flags & fr.KIT_BOOT:
                self._unwrapped = f.yaw_deg
            else:
                self._unwrapped += bam_delta_deg(self._last_bam, f.yaw_bam)
            self._last_bam = f.yaw_bam
            self.t.append(ticks / self.units.hz)
            self.yaw.append(self._unwrapped)
            self.bias.append(self.units.bias_dps(f))


class _Axes:
    """The two panels of the monitor's plot on a matplotlib figure."""

    def __init__(self, fig: Any):
        self.yaw, self.bias = fig.subplots(2, 1, sharex=True)
        (self.l_yaw,) = self.yaw.plot([], [], lw=1.2)
        (self.l_bias,) = self.bias.plot([], [], lw=1.2, color="tab:orange")
        self.yaw.set_ylabel("yaw [deg] (unwrapped)")
        self.bias.set_ylabel("residual bias [deg/s]\n(beyond the start-up offset)")
        self.bias.set_xlabel("kit time t = seq / sample_hz [s]")
        for ax in (self.yaw, self.bias):
            ax.grid(True, alpha=0.3)

    def show(self, trace: PlotTrace) -> None:
        self.l_yaw.set_data(list(trace.t), list(trace.yaw))
        self.l_bias.set_data(list(trace.t), list(trace.bias))
        for ax in (self.yaw, self.bias):
            ax.relim()
            ax.autoscale_view()


class LivePlot:
    """A matplotlib window of the trace (pyplot, an interactive backend, a display)."""

    NON_INTERACTIVE = {"agg", "pdf", "ps", "svg", "pgf", "cairo", "template"}

    def __init__(self, trace: PlotTrace):
        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                     or os.environ.get("WAYLAND_DISPLAY")):
            raise CliError("--plot needs a display, and neither DISPLAY nor WAYLAND_DISPLAY "
                           "is set (run it on the desktop, or `ssh -X`); --save-plot PNG "
                           "alone needs none, and without --plot monitor prints to the "
                           "terminal")
        try:
            import matplotlib
            import matplotlib.pyplot as plt
        except ImportError:
            raise CliError("--plot needs matplotlib: pip install matplotlib") from None
        backend = str(matplotlib.get_backend())
        if backend.lower() in self.NON_INTERACTIVE or "inline" in backend.lower():
            raise CliError(f"--plot needs an interactive matplotlib backend, and matplotlib "
                           f"uses '{backend}' here (install python3-tk or PyQt, or set "
                           "MPLBACKEND=TkAgg / QtAgg); --save-plot PNG alone needs none")
        self.plt = plt
        self.trace = trace
        plt.ion()
        self.fig = plt.figure(figsize=PLOT_SIZE_IN)
        if self.fig.canvas.manager is not None:
            self.fig.canvas.manager.set_window_title("yawkit monitor")
        self.axes = _Axes(self.fig)
        plt.show(block=False)

    def update(self) -> bool:
        """Redraw; False once the window was closed."""
        if not self.plt.fignum_exists(self.fig.number):
            return False
        self.axes.show(self.trace)
        self.fig.canvas.draw_idle()
        self.plt.pause(0.001)
        return True


def check_save_plot(path: str) -> None:
    """Fail before the port opens if the picture could not be written at the end."""
    try:
        import matplotlib.backends.backend_agg  # noqa: F401
    except ImportError:
        raise CliError("--save-plot needs matplotlib: pip install matplotlib") from None
    folder = Path(path).parent
    if not folder.is_dir():
        raise OutputError(f"cannot write {path}: folder {folder} does not exist")


def save_plot(trace: PlotTrace, path: str) -> None:
    """The trace as a PNG, drawn off-screen: a Figure on an Agg canvas, without pyplot,
    so no display is needed and the process's backend is left alone (as
    host/compare/report.py draws)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=PLOT_SIZE_IN)
    FigureCanvasAgg(fig)
    _Axes(fig).show(trace)
    fig.suptitle(f"yawkit monitor: the last {PLOT_WINDOW_S:g} s of kit time", fontsize=10)
    fig.savefig(path, dpi=PLOT_DPI, format="png")


# --------------------------------------------------------------------------- command

def cmd_monitor(args: argparse.Namespace) -> int:
    prof = common.load_profile(args)
    units = Units(prof)
    trace = PlotTrace(units) if args.plot or args.save_plot else None
    if args.save_plot:                                       # before the port: fail fast
        check_save_plot(args.save_plot)
    if args.foxglove_host is not None and args.foxglove is None:
        raise CliError("--foxglove-host HOST: give --foxglove [PORT] too (the server it "
                       "sets the address of)")
    live = LivePlot(trace) if args.plot and trace is not None else None
    fox = None
    if args.foxglove is not None:                            # before the port: fail fast
        fox = foxglove_live.FoxgloveLive(prof, args.foxglove_host or foxglove_live.DEFAULT_HOST,
                                         args.foxglove)
        print(f"yawkit monitor: Foxglove: open a Foxglove WebSocket connection to "
              f"{fox.url()}", file=sys.stderr, flush=True)
    try:
        return _monitor(args, prof, trace, live, fox)
    finally:
        if fox is not None:
            fox.close()


def _monitor(args: argparse.Namespace, prof: profile_mod.Profile, trace: PlotTrace | None,
             live: LivePlot | None, fox: foxglove_live.FoxgloveLive | None) -> int:
    link = common.open_link(args, prof)
    view = MonitorView(prof, link)
    tty = sys.stdout.isatty()
    baud = getattr(link.serial, "baudrate", args.baud)
    title = f"yawkit monitor  {link.name} at {baud} baud   (Ctrl-C to quit)"
    if not tty:
        print(f"# yawkit monitor on {link.name} at {baud} baud: yaw [deg]; sd = its 1-sigma "
              "[deg] (methods that send one); rate = the kit's yaw rate, gyro = the raw z rate [deg/s]; bias = the I-controller [deg/s]; "
              "t = seq / sample_hz [s]; fps = sample frames per second", flush=True)
    interval = max(0.05, args.interval)
    end = None if args.duration is None else time.monotonic() + args.duration
    next_draw = time.monotonic()
    drawn = 0
    code = OK
    view_samples = 0

    def draw() -> None:
        nonlocal drawn
        if tty:
            lines = view.block(title)
            up = f"\x1b[{drawn}F" if drawn else ""
            sys.stdout.write(up + "".join(f"\x1b[2K{line}\n" for line in lines))
            sys.stdout.flush()
            drawn = len(lines)
        else:
            print(view.line(), flush=True)

    with common.StopFlag() as stop, hangup_stops(stop):
        try:
            with link:
                while end is None or time.monotonic() < end:
                    if stop:
                        try:
                            draw()
                        except OSError:              # SIGHUP: the terminal is gone
                            pass
                        break
                    try:
                        frames = link.poll()
                    except link_mod.PortClosed as exc:
                        draw()
                        print(f"yawkit monitor: {exc}", file=sys.stderr)
                        code = PORT_CLOSED
                        break
                    for f in frames:
                        text = None
                        if isinstance(f, fr.SampleFrame) and f.kit_flags & fr.KIT_BOOT:
                            text = link_mod.boot_notice(f, view_samples, prof,
                                                         args.no_reset)
                        elif isinstance(f, fr.ReplyFrame):
                            text = link_mod.event_notice(f)
                        if isinstance(f, fr.SampleFrame):
                            view_samples += 1
                        if text:
                            print(f"yawkit monitor: {text}", file=sys.stderr, flush=True)
                    view.add(frames)
                    if fox is not None:
                        fox.add(frames)
                    if trace is not None:
                        trace.add(frames)
                    now = time.monotonic()
                    if now >= next_draw:
                        draw()
                        next_draw = max(next_draw + interval, now)
                        if live is not None and not live.update():
                            break
                else:
                    draw()
        except KeyboardInterrupt:                            # a second Ctrl-C
            pass
    if trace is not None and args.save_plot:
        try:
            save_plot(trace, args.save_plot)
        except OSError as exc:
            raise OutputError.from_os_error(exc, args.save_plot) from None
        print(f"yawkit monitor: the plot as it was at the end: {args.save_plot}")
    if code == OK and link.samples == 0:
        print("yawkit monitor: " + link.explain("no sample frame received"), file=sys.stderr)
        return FAILED
    return code


def _tcp_port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a TCP port, 0 to 65535")
    return port


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "monitor", help="live view of a kit's telemetry",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=MONITOR_HELP, epilog=common.EXIT_STATUS_HELP)
    common.add_port_args(p)
    common.add_no_reset_arg(p)
    p.add_argument("--plot", action="store_true",
                   help="also a live matplotlib window of yaw and bias (needs a display)")
    p.add_argument("--save-plot", metavar="PNG",
                   help="save the plot of yaw and bias (the last 60 s) as a PNG when monitor "
                        "ends; needs no display and no --plot")
    p.add_argument("--foxglove", type=_tcp_port, nargs="?", const=foxglove_live.DEFAULT_PORT,
                   metavar="PORT",
                   help="also serve the samples live to Foxglove over WebSocket (ROS 2 "
                        f"messages, as record --bag writes), on port PORT (default "
                        f"{foxglove_live.DEFAULT_PORT}; 0: any free port, printed)")
    p.add_argument("--foxglove-host", metavar="HOST",
                   help=f"the address the Foxglove server listens on (default "
                        f"{foxglove_live.DEFAULT_HOST}: this machine only; 0.0.0.0 lets "
                        "anyone on the network watch the kit)")
    p.add_argument("--duration", type=common.positive, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--interval", type=common.positive, default=0.25, metavar="S",
                   help="refresh period (default 0.25 s)")
    p.set_defaults(func=cmd_monitor)

"""Figures and tables in the manner of the paper: Fig. 6 (rate, estimated bias, yaw),
Fig. 9 (trajectory), Fig. 10 (yaw, the last 24 s enlarged, error) and Table 5."""
from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

# Figures are drawn without pyplot, so that importing this module never chooses a
# backend for the process (yawkit monitor --plot needs an interactive one).
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from yawkit.host.compare import methods, no_truth, peers, trajectory
from yawkit.host.compare.evaluate import (
    Metrics,
    _no_truth_context,
    accumulated_error_deg,
    check_methods,
    format_table,
    no_truth_end_heading,
    score,
)
from yawkit.host.compare.no_truth import RealMetrics, score_without_truth
from yawkit.host.estimate import Estimate
from yawkit.host.logio import Log
from yawkit.host.spec.profile import Profile

# One colour per method, the same in every figure: this project's methods in warm colours
# and green, the paper's in blues, grey and pink, the peers in purples, olive and brown.
# hdr and ehdr differ in line style as well as shade; kit (the firmware's own yaw, drawn
# wide and pale under the others) is cyan, apart from zaru's orange (the kit runs zaru).
COLORS: dict[str, str] = {
    "kit": "#17becf",
    "zaru": "#ff7f0e",
    "gyro-odometry": "#2ca02c",
    "augmented": "#d62728",
    "augmented-fixed": "#7f0000",
    "known-bias": "#000000",
    "raw": "#7f7f7f",
    "hdr": "#6baed6",
    "ehdr": "#08519c",
    "augmented-paper": "#e377c2",
    "fusion": "#9467bd",
    "ros_ema": "#bcbd22",
    "kalman": "#393b79",
    "encoder": "#8c564b"}
ALIASES = {"kit (firmware)": "kit"}       # the demo's name for the kit's own yaw
STYLE: dict[str, dict[str, Any]] = {
    "kit": dict(lw=2.6, alpha=0.55, zorder=4),
    "zaru": dict(lw=1.6, zorder=5),
    "gyro-odometry": dict(lw=1.4, zorder=5),
    "augmented": dict(lw=1.4, zorder=5),
    "augmented-fixed": dict(lw=1.0, ls="--", zorder=5),
    "known-bias": dict(lw=0.8, ls=":", zorder=3),
    "raw": dict(lw=1.0, ls=":"),
    "hdr": dict(lw=1.2, ls="-"),
    "ehdr": dict(lw=1.2, ls="--"),
    "augmented-paper": dict(lw=1.2, ls="-."),
    "fusion": dict(lw=1.0),
    "ros_ema": dict(lw=1.0, ls="-."),
    "kalman": dict(lw=1.0, ls="--"),
    "encoder": dict(lw=1.0, ls=(0, (5, 1, 1, 1)))}
# Names not in COLORS (a caller's own estimate) take these in turn, none of them a method's.
SPARE_COLORS = ("#a6761d", "#1b9e77", "#e7298a", "#66a61e", "#e6ab02", "#666666")
# The panels methods are split into: ours, the paper's, the peers; anything else last.
GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("this project's methods", ("kit", "zaru", "gyro-odometry", "augmented",
                                "augmented-fixed", "known-bias")),
    ("the paper's methods", ("raw", "hdr", "ehdr", "augmented-paper")),
    ("peers", ("fusion", "ros_ema", "kalman", "encoder")),
)
OTHERS = "other estimates"
MAX_CURVES = 5          # methods in one panel (the true curve besides)
BEST = 4                # methods in the "best few" panels


def canonical(name: str) -> str:
    return ALIASES.get(name, name)


def color_of(name: str) -> str:
    """The method's colour in every figure (a spare one for a name the kit does not know,
    the same for the same name)."""
    name = canonical(name)
    if name in COLORS:
        return COLORS[name]
    return SPARE_COLORS[sum(name.encode()) % len(SPARE_COLORS)]


def panels(names: Sequence[str]) -> list[tuple[str, list[str]]]:
    """names split into panels of at most MAX_CURVES: by group (GROUPS, then OTHERS), a
    group with more split in parts; the groups' titles, "(1/2)" etc. on a split one."""
    members: dict[str, list[str]] = {}
    for name in names:
        group = next((title for title, group_names in GROUPS
                      if canonical(name) in group_names), OTHERS)
        members.setdefault(group, []).append(name)
    out: list[tuple[str, list[str]]] = []
    for title in [t for t, _ in GROUPS] + [OTHERS]:
        found = members.get(title, [])
        parts = [found[i:i + MAX_CURVES] for i in range(0, len(found), MAX_CURVES)]
        for k, part in enumerate(parts):
            out.append((title + (f" ({k + 1}/{len(parts)})" if len(parts) > 1 else ""), part))
    return out


TRUTH: dict[str, Any] = dict(color="black", lw=1.0, ls="--", label="true", zorder=6)
DPI = 110
ZOOM_S = 24.0


# --------------------------------------------------------------------------- thinning
# A figure is at most about 1300 pixels wide (11-12 in at DPI); a curve of a day's log has
# 4.3 M samples. Each curve is drawn through `thin`: per bin of consecutive samples (many
# bins per pixel column) the first and the last sample and the bin's minimum and maximum,
# in their order, so the drawn line covers every pixel the full line covers (spikes kept,
# no aliasing) with at most 4 * THIN_BINS points. Only what is drawn is thinned: the
# numbers in report.md are computed on every sample.
THIN_BINS = 2048
# The whole-length work on a curve (thinning, unwrapping, dead reckoning) goes a chunk of
# samples at a time, with the same operations on the same values: a day's curve is 35 MB
# an array, and np.unwrap alone made six of them at once.
CHUNK = 1 << 16


def thin(*curves: np.ndarray, bins: int | None = None) -> np.ndarray:
    """Indices (sorted, unique) of the samples to draw of curves of one length: for each
    of `bins` runs of consecutive samples, its first and last sample and, for each curve,
    the run's minimum and maximum (a NaN in a run is kept too: the line breaks there).
    All indices when there are no more than 4 * bins samples (bins: THIN_BINS if None)."""
    bins = THIN_BINS if bins is None else bins
    n = len(curves[0]) if curves else 0
    if n <= 4 * bins:
        return np.arange(n)
    size = -(-n // bins)                  # samples per run, the last run shorter
    starts = np.arange(0, n, size)
    keep = [starts, np.minimum(starts + size, n) - 1]
    full = (n // size) * size
    rows_at_a_time = max(1, CHUNK // size)
    for curve in curves:
        y = np.asarray(curve, dtype=float)
        for part, offset in ((y[:full].reshape(-1, size), 0), (y[full:][None, :], full)):
            for first in range(0, part.shape[0] if part.size else 0, rows_at_a_time):
                runs = part[first:first + rows_at_a_time]
                base = offset + (first + np.arange(runs.shape[0])) * size
                nan = np.isnan(runs)
                if not nan.any():
                    keep.append(base + np.argmin(runs, axis=1))
                    keep.append(base + np.argmax(runs, axis=1))
                    continue
                keep.append(base + np.argmin(np.where(nan, np.inf, runs), axis=1))
                keep.append(base + np.argmax(np.where(nan, -np.inf, runs), axis=1))
                keep.append((base + np.argmax(nan, axis=1))[nan.any(axis=1)])
    return np.unique(np.concatenate(keep))


def _plot(ax: Axes, x: np.ndarray, y: np.ndarray, *args: Any, **style: Any) -> None:
    """ax.plot of y against x thinned (`thin`) by y's extremes, and by x's when x is not
    time (a path in the X-Y plane)."""
    x, y = np.asarray(x), np.asarray(y)
    keep = thin(y) if _is_time(x) else thin(x, y)
    ax.plot(x[keep], y[keep], *args, **style)


def _is_time(x: np.ndarray) -> bool:
    """x is one-dimensional and never decreases (np.diff taken a chunk at a time)."""
    if x.ndim != 1 or x.size < 2:
        return x.ndim == 1
    return bool(x[-1] >= x[0]) and all(bool(np.all(np.diff(x[i:i + CHUNK + 1]) >= 0))
                                       for i in range(0, x.size - 1, CHUNK))


def _style(name: str, label: str | None = None) -> dict[str, Any]:
    return {**STYLE.get(canonical(name), dict(lw=1.0)), "color": color_of(name),
            "label": name if label is None else label}


def _unwrap_chunks(yaw_deg: np.ndarray) -> Iterator[np.ndarray]:
    """np.unwrap(np.radians(yaw_deg)) in consecutive chunks of at most CHUNK samples: the
    same values bit for bit (np.unwrap's own operations at its default period, the sample
    before a chunk and the running sum of the corrections carried over), without the
    temporaries of the whole length that np.unwrap makes."""
    y = np.asarray(yaw_deg)
    period = 2 * math.pi
    high = period / 2
    low = -high
    before: np.ndarray | None = None           # the radians of the sample before
    carried: np.ndarray | None = None          # the corrections' sum up to it
    for start in range(0, len(y), CHUNK):
        p = np.radians(y[start:start + CHUNK])
        dd = np.diff(p) if before is None else np.diff(np.concatenate((before, p)))
        ddmod = np.mod(dd - low, period) + low
        np.copyto(ddmod, high, where=(ddmod == low) & (dd > 0))
        correction = ddmod - dd
        np.copyto(correction, 0, where=abs(dd) < high)
        # a cumulative sum is sequential: started from the sum so far it goes on exactly
        total = correction.cumsum() if carried is None else \
            np.concatenate((carried, correction)).cumsum()[1:]
        if total.size:
            carried = total[-1:]
        yield np.concatenate((p[:1], p[1:] + total)) if before is None else p + total
        before = p[-1:]


def _unwrapped(yaw_deg: np.ndarray) -> np.ndarray:
    """np.degrees(np.unwrap(np.radians(yaw_deg))), the same values, a chunk at a time."""
    out = np.empty(len(yaw_deg))
    pos = 0
    for part in _unwrap_chunks(yaw_deg):
        np.degrees(part, out=out[pos:pos + len(part)])
        pos += len(part)
    return out


def _increments(counts: np.ndarray, start: int, stop: int) -> np.ndarray:
    """np.diff(counts, prepend=counts[:1])[start:stop] (Log.increments) without the rest."""
    if not start:
        return np.diff(counts[:stop], prepend=counts[:1])
    return np.diff(counts[start - 1:stop])


def _distance(log: Log, profile: Profile, start: int, stop: int) -> np.ndarray:
    """trajectory.distance_per_sample_m(log, profile)[start:stop], the same values, made
    for those samples only."""
    enc = profile.encoders
    ticks = 0.5 * (enc.left_sign * _increments(log.enc_left, start, stop)
                   + enc.right_sign * _increments(log.enc_right, start, stop))
    return ticks * profile.tick_length_m


def _dead_reckon(log: Log, profile: Profile, yaw_deg: np.ndarray,
                 start: tuple[float, float]) -> trajectory.Path2D:
    """trajectory.dead_reckon(trajectory.distance_per_sample_m(log, profile), yaw_deg,
    start), the same values, a chunk at a time (the distance, the unwrap, the headings and
    the products are not made for the whole length)."""
    n = len(yaw_deg)
    x_m, y_m = np.empty(n), np.empty(n)
    pos = 0
    before: np.ndarray | None = None
    carried: list[np.ndarray | None] = [None, None]
    for yaw in _unwrap_chunks(np.asarray(yaw_deg, dtype=float)):
        k = len(yaw)
        heading = np.concatenate([yaw[:1], 0.5 * (yaw[1:] + yaw[:-1])]) if before is None \
            else 0.5 * (yaw + np.concatenate((before, yaw[:-1])))
        distance = _distance(log, profile, pos, pos + k)
        for j, (trig, out) in enumerate(((np.cos, x_m), (np.sin, y_m))):
            travel = distance * trig(heading)
            last = carried[j]
            sums = travel.cumsum() if last is None else \
                np.concatenate((last, travel)).cumsum()[1:]
            if sums.size:
                carried[j] = sums[-1:]
            np.add(start[j], sums, out=out[pos:pos + k])
        before = yaw[-1:]
        pos += k
    return trajectory.Path2D(x_m, y_m)


def _save(fig: Figure, path: Path) -> Path:
    # The Agg canvas attached explicitly: no pyplot, no process-wide backend.
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=DPI)
    return path


@dataclass
class Line:
    """A curve as drawn: thinned (`thin`), its own copy (the full arrays can go)."""
    x: np.ndarray
    y: np.ndarray


def _line(x: np.ndarray, y: np.ndarray) -> Line:
    x, y = np.asarray(x), np.asarray(y)
    keep = thin(y) if _is_time(x) else thin(x, y)
    return Line(x[keep].copy(), y[keep].copy())


@dataclass
class Sketch:
    """What the figures draw of one method (or of the truth), thinned: made while its
    estimate is held, the estimate let go after it. max_abs_err_deg: its score's max |err|
    (NaN without truth), which ranks it and chooses the error panels' scales."""
    name: str
    yaw: Line
    zoom: Line | None = None
    error: Line | None = None
    rate: Line | None = None
    bias: Line | None = None
    path: Line | None = None
    path_x: Line | None = None
    path_y: Line | None = None
    max_abs_err_deg: float = math.nan


def _draw(ax: Axes, line: Line | None, **style: Any) -> None:
    if line is not None:
        ax.plot(line.x, line.y, **style)


class Context:
    """What every method's sketch is measured against, made once per log: the zoom
    window, whether there are paths (the encoders' distance steered by each yaw) and the
    true path's start."""

    def __init__(self, log: Log, profile: Profile, zoom_s: float = ZOOM_S) -> None:
        t = log.t
        self.zoom_s = zoom_s
        self.zoom_from = int(np.searchsorted(t, t[-1] - zoom_s))
        self.profile = profile
        self.paths = log.has_encoders          # a gyro-only log has no distance: no paths
        has_truth = self.paths and (
            log.yaw_true is not None or ("x_true" in log.extra and "y_true" in log.extra))
        path = None
        if has_truth:     # trajectory.true_path, the dead reckoning a chunk at a time
            path = trajectory.Path2D(np.asarray(log.extra["x_true"], dtype=float),
                                     np.asarray(log.extra["y_true"], dtype=float)) \
                if "x_true" in log.extra and "y_true" in log.extra \
                else _dead_reckon(log, profile, log.require_truth(), (0.0, 0.0))
        self.start = (float(path.x_m[0]), float(path.y_m[0])) if path is not None else (0.0, 0.0)
        self.truth: Sketch | None = None
        if log.yaw_true is not None:
            yaw = _unwrapped(log.yaw_true)
            self.truth = Sketch("true", _line(t, yaw), zoom=Line(t[self.zoom_from:].copy(),
                                                                  yaw[self.zoom_from:].copy()))
            del yaw
        if path is not None:
            truth = self.truth or Sketch("true", Line(t[:0], t[:0]))
            truth.path, truth.path_x, truth.path_y = (
                _line(path.x_m, path.y_m), _line(t, path.x_m), _line(t, path.y_m))
            self.truth = truth
        self.extent_m = path.extent_m if path is not None else 0.0


def sketch(log: Log, context: Context, name: str, est: Estimate,
           max_abs_err_deg: float = math.nan) -> Sketch:
    """One method's curves, thinned; its full arrays are not kept."""
    t = log.t
    yaw = _unwrapped(est.yaw_deg)
    out = Sketch(name, _line(t, yaw), max_abs_err_deg=max_abs_err_deg,
                 zoom=Line(t[context.zoom_from:].copy(), yaw[context.zoom_from:].copy()))
    del yaw
    if log.yaw_true is not None:
        out.error = _line(t, accumulated_error_deg(est, log))
    if "rate_dps" in est.extra:
        out.rate = _line(t, est.extra["rate_dps"])
    if est.extra.get("bias_total_dps") is not None:
        out.bias = _line(t, est.extra["bias_total_dps"])
    if context.paths:
        track = _dead_reckon(log, context.profile, est.yaw_deg, context.start)
        if context.truth is None or context.truth.path is None:   # no true path: the widest
            context.extent_m = max(context.extent_m, track.extent_m)
        out.path, out.path_x, out.path_y = (_line(track.x_m, track.y_m),
                                            _line(t, track.x_m), _line(t, track.y_m))
    return out


def best(sketches: Sequence[Sketch], n: int = BEST) -> list[Sketch]:
    """The n with the least max |err| (in the given order without truth), in given order."""
    ranked = sorted(range(len(sketches)), key=lambda i: (
        math.isnan(sketches[i].max_abs_err_deg), sketches[i].max_abs_err_deg
        if not math.isnan(sketches[i].max_abs_err_deg) else i))
    keep = sorted(ranked[:n])
    return [sketches[i] for i in keep]


def _grouped(sketches: Sequence[Sketch]) -> list[tuple[str, list[Sketch]]]:
    by_name = {s.name: s for s in sketches}
    return [(title, [by_name[n] for n in names]) for title, names in
            panels([s.name for s in sketches])]


def _legend(fig: Figure, axes: Sequence[Axes], notes: dict[str, str] | None = None) -> None:
    """One legend for the whole figure, outside the axes, each method once (with its note:
    an error off scale), in drawing order, then the truth."""
    seen: dict[str, Artist] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(label, handle)
    last = [label for label in (TRUTH["label"], "start") if label in seen]
    labels = [label for label in seen if label not in last] + last
    notes = notes or {}
    fig.legend([seen[label] for label in labels],
               [label + (f"\n  ({notes[label]})" if label in notes else "") for label in labels],
               loc="outside right upper", fontsize=8)


def _grid(fig: Figure, rows: int, cols: int, spanning: int) -> tuple[list[Axes], list[list[Axes]]]:
    """`spanning` rows of one wide panel, then rows of `cols` panels side by side."""
    grid = fig.add_gridspec(rows, cols)
    wide = [fig.add_subplot(grid[r, :]) for r in range(spanning)]
    split = [[fig.add_subplot(grid[r, c]) for c in range(cols)] for r in range(spanning, rows)]
    return wide, split


def fig_rate_bias_yaw(sketches: Sequence[Sketch], truth: Sketch | None, log: Log, path: Path,
                      names: tuple[str, ...] = ("ehdr", "augmented", "zaru")) -> Path:
    """Fig. 6 style: (a) yaw rate of `names` (those that report one), then per group of
    methods (ours, the paper's, the peers: `panels`) (b) the estimated biases and (c) the
    yaw angles."""
    t = log.t
    groups = _grouped(sketches)
    cols = max(1, len(groups))
    fig = Figure(figsize=(max(11.0, 3.6 * cols + 2), 9), layout="constrained")
    (ax_rate,), (bias_row, yaw_row) = _grid(fig, 3, cols, 1)
    for s in sketches:
        if canonical(s.name) in names:
            _draw(ax_rate, s.rate, **_style(s.name))
    if "rate_true" in log.extra:
        _plot(ax_rate, t, log.extra["rate_true"], **TRUTH)
    ax_rate.set_ylabel("yaw rate [deg/s]")
    ax_rate.set_title("(a) yaw rate")
    bias_true = _line(t, log.extra["bias_true"]) if "bias_true" in log.extra else None
    for k, (title, members) in enumerate(groups):
        ax_b, ax_y = bias_row[k], yaw_row[k]
        for s in members:
            _draw(ax_b, s.bias, **_style(s.name))
            _draw(ax_y, s.yaw, **_style(s.name))
        _draw(ax_b, bias_true, **TRUTH)
        if truth is not None and truth.yaw.x.size:
            _draw(ax_y, truth.yaw, **TRUTH)
        ax_b.set_title(f"(b) estimated bias: {title}", fontsize=9)
        ax_y.set_title(f"(c) yaw angle: {title}", fontsize=9)
        ax_y.set_xlabel("time [s]")
        if not any(s.bias is not None for s in members):
            ax_b.text(0.5, 0.5, "no bias estimate", ha="center", va="center",
                      transform=ax_b.transAxes, fontsize=9)
    bias_row[0].set_ylabel("zero-rate bias [deg/s]")
    yaw_row[0].set_ylabel("yaw [deg] (unwrapped)")
    axes = [ax_rate, *bias_row, *yaw_row]
    for ax in axes:
        ax.grid(alpha=0.3)
    _legend(fig, axes)
    return _save(fig, path)


def _zoom_limits(truth: np.ndarray) -> tuple[float, float]:
    """The enlargement's yaw range: the true yaw's, with a margin. A method far off (e-HDR
    on the rate table) leaves it rather than squashing the others into a line."""
    low, high = float(np.min(truth)), float(np.max(truth))
    margin = max(10.0, 0.15 * (high - low))
    return low - margin, high + margin


GOOD_FACTOR = 4.0     # an error panel's scale: methods within this x the panel's best max |err|
MIN_ERROR_SCALE_DEG = 2.0


def error_scale(members: Sequence[Sketch]) -> tuple[tuple[float, float] | None, list[Sketch]]:
    """An error panel's y-range, chosen from its good methods (max |err| within GOOD_FACTOR
    of the panel's best, or MIN_ERROR_SCALE_DEG), and the methods off that scale. None: no
    method has an error curve."""
    scored = [s for s in members if s.error is not None and np.isfinite(s.max_abs_err_deg)]
    if not scored:
        return None, []
    limit = max(MIN_ERROR_SCALE_DEG, GOOD_FACTOR * min(s.max_abs_err_deg for s in scored))
    good = [s for s in scored if s.max_abs_err_deg <= limit]
    low = min(float(np.nanmin(s.error.y)) for s in good if s.error is not None)
    high = max(float(np.nanmax(s.error.y)) for s in good if s.error is not None)
    pad = max(0.5, 0.1 * (high - low))
    return (min(low, 0.0) - pad, max(high, 0.0) + pad), [s for s in scored if s not in good]


def fig_yaw_zoom_error(sketches: Sequence[Sketch], truth: Sketch, log: Log, path: Path,
                       zoom_s: float = ZOOM_S) -> Path:
    """Fig. 10 style: (a) yaw of the best few methods, (b) their last zoom_s seconds
    enlarged, (c) yaw error per group (ours, the paper's, the peers), each panel's scale
    chosen from its good methods, those off it named in the legend."""
    groups = _grouped(sketches)
    cols = max(1, len(groups))
    fig = Figure(figsize=(max(11.0, 3.6 * cols + 2), 9.5), layout="constrained")
    (ax_yaw, ax_zoom), (err_row,) = _grid(fig, 3, cols, 2)
    top = best(sketches)
    off_zoom: list[str] = []
    low, high = _zoom_limits(truth.zoom.y) if truth.zoom is not None else (-180.0, 180.0)
    for s in top:
        _draw(ax_yaw, s.yaw, **_style(s.name))
        _draw(ax_zoom, s.zoom, **_style(s.name))
        if s.zoom is not None and np.all((s.zoom.y < low) | (s.zoom.y > high)):
            off_zoom.append(s.name)
    _draw(ax_yaw, truth.yaw, **TRUTH)
    _draw(ax_zoom, truth.zoom, **TRUTH)
    ax_zoom.set_ylim(low, high)
    if off_zoom:
        ax_zoom.text(0.01, 0.03, "off scale: " + ", ".join(off_zoom), fontsize=9,
                     transform=ax_zoom.transAxes)
    few = ", ".join(s.name for s in top)
    ax_yaw.set_title(f"(a) yaw angle (unwrapped): the {len(top)} with the least max |err| "
                     f"({few})", fontsize=10)
    ax_zoom.set_title(f"(b) enlarged: last {zoom_s:g} s, around the true yaw", fontsize=10)
    ax_yaw.set_ylabel("yaw [deg]")
    ax_zoom.set_ylabel("yaw [deg]")
    notes: dict[str, str] = {}
    for k, (title, members) in enumerate(groups):
        ax = err_row[k]
        for s in members:
            _draw(ax, s.error, **_style(s.name))
        ax.axhline(0.0, color="black", lw=0.6)
        scale, off = error_scale(members)
        if scale is not None:
            ax.set_ylim(*scale)
        for s in off:
            notes[s.name] = f"error off scale: max |err| {s.max_abs_err_deg:.0f} deg"
        if off:
            ax.text(0.01, 0.03, "off scale: " + ", ".join(s.name for s in off), fontsize=8,
                    transform=ax.transAxes)
        ax.set_title(f"(c) yaw error: {title}", fontsize=9)
        ax.set_xlabel("time [s]")
    err_row[0].set_ylabel("error [deg] (estimate - true, accumulated)")
    axes = [ax_yaw, ax_zoom, *err_row]
    for ax in axes:
        ax.grid(alpha=0.3)
    _legend(fig, axes, notes)
    return _save(fig, path)


# A path smaller than this (a turn on the spot, a robot standing still) is a dot in an
# X-Y figure: not drawn.
MIN_EXTENT_M = 0.05


def fig_trajectory(sketches: Sequence[Sketch], context: Context, path: Path) -> Path | None:
    """Fig. 9 style: (a) X-Y per group of methods, the true path and each method's path
    dead-reckoned from the encoder distance with its yaw; (b) X and (c) Y against time of
    the best few. None (nothing written) when the robot did not travel."""
    if context.extent_m < MIN_EXTENT_M or not sketches:
        return None
    truth = context.truth if context.truth is not None and context.truth.path is not None \
        else None
    groups = _grouped(sketches)
    cols = max(2, len(groups))
    fig = Figure(figsize=(max(12.0, 3.6 * cols + 2), 9), layout="constrained")
    grid = fig.add_gridspec(2, cols, height_ratios=[1.3, 1.0])
    xy_row = [fig.add_subplot(grid[0, c]) for c in range(len(groups))]
    half = cols // 2
    ax_x, ax_y = fig.add_subplot(grid[1, :half]), fig.add_subplot(grid[1, half:])
    start = truth.path if truth is not None and truth.path is not None else sketches[0].path
    for k, (title, members) in enumerate(groups):
        ax = xy_row[k]
        for s in members:
            _draw(ax, s.path, **_style(s.name))
        if truth is not None:
            _draw(ax, truth.path, **{**TRUTH, "lw": 1.6})
        if start is not None:
            ax.plot(start.x[:1], start.y[:1], "ko", ms=6, zorder=7, label="start")
        # datalim: equal scales without shrinking the panel to the true track's box.
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_title(f"(a) X-Y: {title}", fontsize=9)
    xy_row[0].set_ylabel("y [m]")
    top = best(sketches)
    for s in top:
        _draw(ax_x, s.path_x, **_style(s.name))
        _draw(ax_y, s.path_y, **_style(s.name))
    if truth is not None:
        _draw(ax_x, truth.path_x, **TRUTH)
        _draw(ax_y, truth.path_y, **TRUTH)
    ax_x.set_title(f"(b) X vs t: the {len(top)} with the least max |err|", fontsize=9)
    ax_x.set_ylabel("x [m]")
    ax_y.set_title(f"(c) Y vs t: the {len(top)} with the least max |err|", fontsize=9)
    ax_y.set_ylabel("y [m]")
    for ax in (ax_x, ax_y):
        ax.set_xlabel("time [s]")
    axes = [*xy_row, ax_x, ax_y]
    for ax in axes:
        ax.grid(alpha=0.3)
    _legend(fig, axes)
    return _save(fig, path)


def fig_zaru_bias(log: Log, estimate: Estimate, path: Path) -> Path:
    """ZARU's bias estimate (the whole zero-rate offset) with its 2-sigma band, against the
    simulator's true bias when the log has it; the fused rest blocks and the gate's
    rejections marked on it."""
    t = log.t
    total = np.asarray(estimate.extra["bias_total_dps"], dtype=float)
    sd = np.asarray(estimate.extra["bias_sd_dps"], dtype=float)
    fig = Figure(figsize=(11, 4.5), layout="constrained")
    ax = fig.subplots()
    low, high = total - 2 * sd, total + 2 * sd
    band = thin(low, high)
    ax.fill_between(t[band], low[band], high[band], color="tab:orange", alpha=0.25,
                    lw=0, label="zaru ±2σ")
    del low, high
    _plot(ax, t, total, color="tab:orange", lw=1.2, label="zaru bias estimate")
    if "bias_true" in log.extra:
        _plot(ax, t, np.asarray(log.extra["bias_true"], dtype=float), **TRUTH)
    marks: tuple[tuple[str, dict[str, Any]], ...] = (
        ("fused", dict(marker="|", color="tab:green", label="block fused")),
        ("rejected", dict(marker="x", color="tab:red", label="block rejected")))
    for key, style in marks:
        mask = np.asarray(estimate.extra.get(key, np.zeros(len(t), bool)), dtype=bool)
        if mask.any():
            ax.plot(t[mask], total[mask], ls="none", ms=4, alpha=0.6, **style)
    finite = total[np.isfinite(total)]
    if finite.size:
        lo, hi = np.percentile(finite, [1, 99])
        pad = max(0.05, 0.3 * (hi - lo))
        ax.set_ylim(lo - pad, hi + pad)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("zero-rate bias [deg/s]")
    ax.set_title("ZARU: the bias learned from blocks at rest")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
    return _save(fig, path)


CAPTIONS = {   # figure key -> caption; the caption's first words are the alt text
    "fig_zaru_bias": "ZARU bias: the estimate with its 2-sigma band against the true bias, "
                     "fused blocks and gate rejections marked.",
    "fig_rate_bias_yaw": "Fig. 6 style: (a) corrected yaw rate, (b) estimated zero-rate bias, "
                         "(c) yaw angle.",
    "fig_trajectory": "Fig. 9 style: the true path and each method's dead-reckoned path "
                      "(encoder distance per sample, steered by that method's yaw): "
                      "(a) X-Y, (b) X vs t, (c) Y vs t.",
    "fig_yaw_error": "Fig. 10 style: (a) yaw angle, (b) the last seconds enlarged, "
                     "(c) yaw error.",
}


# A method that runs at the profile's [filter] values reads these keys of it (besides the
# keys it is tuned on): its own prefix.
PROFILE_PREFIX = {"zaru": "zaru_", "gyro-odometry": "odo_"}


def profile_params(name: str, profile: Profile) -> dict[str, Any]:
    """The [filter] values a method running at the profile's runs at: the keys it is tuned
    on (tuned.toml) and those with its prefix, each at the profile's value."""
    base = name.removesuffix("-fixed")
    keys = list(methods.TUNED.get(base, {}))
    prefix = PROFILE_PREFIX.get(base)
    fields = vars(profile.filter)
    if prefix:
        keys += [k for k in fields if k.startswith(prefix) and k not in keys]
    return {k: fields[k] for k in keys if k in fields}


def _values(params: dict[str, Any]) -> str:
    return ", ".join(f"{k} {v}" for k, v in params.items())


def _params_text(name: str, profile: Profile) -> str:
    """Which parameters a method ran at, for report.md (methods.params_for's rule), each
    at its own values."""
    params = methods.params_for(name, profile)
    if methods.runs_at_profile(name, profile):
        own = {**profile_params(name, profile), **params}
        return f"`{name}` at the profile's" + (f" {_values(own)}" if own else "")
    if not params:
        return f"`{name}` has none"
    return f"`{name}` at its tuned {_values(params)}"


@dataclass
class Report:
    """What write_report wrote, and the scores in its table (every sample)."""
    written: dict[str, Path]
    metrics: dict[str, Metrics] = field(default_factory=dict)
    real: dict[str, RealMetrics] = field(default_factory=dict)

    def table(self, markdown: bool = False) -> str:
        if self.metrics or not self.real:
            return format_table(self.metrics, markdown=markdown)
        return no_truth.format_table(self.real, markdown=markdown)


# What the report reads of an estimate besides its yaw: the sketches' rate and whole bias,
# ZARU's figure's band and marks, and without truth the unwrapped yaw the score takes.
SKETCHED = ("rate_dps", "bias_total_dps")
ZARU_FIGURE = ("bias_sd_dps", "fused", "rejected")
NO_TRUTH_SCORE = ("yaw_unwrapped_deg",)


def for_report(name: str, est: Estimate, has_truth: bool) -> Estimate:
    """The estimate with only what the report reads of it (SKETCHED, ...): the rest of a
    method's outputs (flags, its sd, a second bias) is let go before it is scored."""
    keys = SKETCHED + (ZARU_FIGURE if name == "zaru" else ()) \
        + (() if has_truth else NO_TRUTH_SCORE)
    return Estimate(est.name, est.yaw_deg,
                    extra={k: est.extra[k] for k in keys if k in est.extra})


def run_one_at_a_time(log: Log, profile: Profile,
                      names: Sequence[str]) -> Iterator[tuple[str, Estimate]]:
    """Each method's estimate in turn (evaluate.check_methods first): the caller lets each
    go before the next is made, so that one is held at a time."""
    check_methods(list(names))
    with peers.shared(log):
        for name in names:
            yield name, methods.run(name, log, profile)


def write_report(log: Log, profile: Profile,
                 estimates: Mapping[str, Estimate] | Iterable[tuple[str, Estimate]],
                 out_dir: str | Path, title: str = "",
                 final_yaw_deg: float | None = None,
                 turns: int | None = None,
                 notes: Sequence[str] = ()) -> dict[str, Path]:
    """make_report's files."""
    return make_report(log, profile, estimates, out_dir, title, final_yaw_deg, turns,
                       notes).written


def make_report(log: Log, profile: Profile,
                estimates: Mapping[str, Estimate] | Iterable[tuple[str, Estimate]],
                out_dir: str | Path, title: str = "",
                final_yaw_deg: float | None = None,
                turns: int | None = None,
                notes: Sequence[str] = ()) -> Report:
    """All figures plus report.md (Table 5 style) into out_dir; returns what it wrote and
    the table's scores. estimates: a mapping, or (name, estimate) pairs made one at a time
    (run_one_at_a_time): each is scored on every sample and sketched (thinned curves), then
    let go, so that a day's log needs one estimate's memory, not every method's.
    A log without yaw_true is scored without ground truth (no error figure; the table of
    host/compare/no_truth.py, with closure errors against final_yaw_deg plus `turns` whole
    turns, or the encoders' count of them, if given). notes: lines said of the log (rows
    skipped), each a paragraph under the header."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    has_truth = log.yaw_true is not None
    pairs = iter(estimates.items()) if isinstance(estimates, Mapping) else iter(estimates)
    context = Context(log, profile)
    result = Report({})
    written: dict[str, Path] = {}
    end = None
    if not has_truth:
        encoder_yaw, spans = _no_truth_context(log, profile, None)
        end = no_truth_end_heading(log, profile, final_yaw_deg, turns)
    sketches: list[Sketch] = []
    names: list[str] = []
    for name, est in pairs:
        names.append(name)
        est = for_report(name, est, has_truth)
        if has_truth:
            m = score(est, log)
            result.metrics[name] = m
            sketches.append(sketch(log, context, name, est, m.max_abs_err_deg))
        else:
            result.real[name] = score_without_truth(est, log, profile, encoder_yaw, spans, end)
            sketches.append(sketch(log, context, name, est))
        if name == "zaru" and "bias_sd_dps" in est.extra:
            written["fig_zaru_bias"] = fig_zaru_bias(log, est, out / "zaru_bias.png")
        del est
    figures = {"fig_rate_bias_yaw": fig_rate_bias_yaw(sketches, context.truth, log,
                                                      out / "fig6_rate_bias_yaw.png")}
    traj = fig_trajectory(sketches, context, out / "fig9_trajectory.png")
    if traj:
        figures["fig_trajectory"] = traj
    if "fig_zaru_bias" in written:
        figures["fig_zaru_bias"] = written["fig_zaru_bias"]
    if has_truth and context.truth is not None:
        figures["fig_yaw_error"] = fig_yaw_zoom_error(sketches, context.truth, log,
                                                      out / "fig10_yaw_error.png")
    written = figures
    table = result.table(markdown=True)
    if not has_truth:
        table += "\n\n" + "\n\n".join(no_truth.legend(result.real))
    duration = log.t[-1] - log.t[0]
    lines = [f"# Yaw estimation report{': ' + title if title else ''}", "",
             f"Log: `{Path(log.source).name}`, {len(log)} samples, {duration:.1f} s at "
             f"{profile.kit.sample_hz} Hz. Profile: `{Path(profile.source).name}` (the kit's "
             f"method: `{profile.filter.method}`).", ""]
    for note in notes:
        lines += [f"Note: {note}.", ""]
    known = [name for name in names if name in methods.METHODS]
    if known:
        lines += ["Parameters: " + "; ".join(_params_text(name, profile) for name in known)
                  + ".", ""]
    if not has_truth:
        lines += ["The log has no `yaw_true` (a real recording): each method is scored by its "
                  "final yaw next to the encoder heading, its closure error against the known "
                  "end heading"
                  + (f" ({end.describe()})" if end is not None else
                     " (none given: pass --final-yaw DEG or --closed-loop)")
                  + " and its drift while the wheels stood still "
                  "(docs/formats.md).", ""]
    lines += ["## Quantitative results (in the manner of the paper's Table 5)", "",
              table, "",
              "## Figures", ""]
    for key, path in written.items():
        caption = CAPTIONS[key]
        lines += [f"![{caption.split(':')[0]}]({path.name})", "", f"*{caption}*", ""]
    if not traj:
        lines += [f"No Fig. 9 (trajectory): the robot stayed within {MIN_EXTENT_M} m.", ""]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    written["report"] = report
    result.written = written
    return result

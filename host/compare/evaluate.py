"""Run yaw methods on a log with ground truth and score them."""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from yawkit.host.compare import methods, peers
from yawkit.host.compare.no_truth import (
    EndHeading,
    RealMetrics,
    StillSpans,
    end_heading,
    score_without_truth,
    still_spans,
)
from yawkit.host.estimate import Estimate, wrap_deg
from yawkit.host.logio import Log
from yawkit.host.spec.profile import Profile

METHODS = methods.METHODS              # name -> Method (host/compare/methods.py)
DEFAULT_METHODS = methods.DEFAULT_METHODS


@dataclass(frozen=True)
class Metrics:
    final_abs_err_deg: float   # |error| at the last sample
    max_abs_err_deg: float
    rms_err_deg: float
    drift_deg_per_h: float     # slope of a least-squares line through the error

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def yaw_error_deg(estimate: Estimate, log: Log) -> np.ndarray:
    """Estimate minus truth, wrapped to (-180, 180]."""
    return np.asarray(wrap_deg(estimate.yaw_deg - log.require_truth()))


def accumulated_error_deg(estimate: Estimate, log: Log) -> np.ndarray:
    """The error unwrapped over time [deg], so that an estimate that has drifted by 350 deg
    shows 350, not 10 (the error changes by far less than 180 deg between two samples):
    np.degrees(np.unwrap(np.radians(yaw_error_deg(estimate, log)))), compiled when it can
    be (the same values; a NaN may differ in its sign bit)."""
    truth = peers.derived(log, "truth", lambda: np.ascontiguousarray(log.require_truth(),
                                                                     dtype=float))
    err = peers.compiled(lambda native: native.unwrapped_error(estimate.yaw_deg, truth))
    if err is None:
        err = np.degrees(np.unwrap(np.radians(yaw_error_deg(estimate, log))))
    return err


def centred_time(t: np.ndarray) -> tuple[np.ndarray, float]:
    """t - mean(t) and the sum of its squares: drift_slope's part that is the same for
    every method on a log."""
    tc = t - np.mean(t)
    return tc, float(np.sum(tc * tc))


def drift_slope(t: np.ndarray, err: np.ndarray,
                centred: tuple[np.ndarray, float] | None = None,
                work: np.ndarray | None = None) -> float:
    """Slope of the least-squares line through err over t, from the centred sums:
    sum((t - mean t) (err - mean err)) / sum((t - mean t)^2) (numpy's pairwise sums;
    centred: centred_time(t), when already known; work: an array like err to use). It
    replaces np.polyfit(t, err, 1)[0] (a QR/SVD solve, 40 times slower on a day's log),
    from which it differs by rounding only (docs/host_tools.md)."""
    tc, sum_tt = centred_time(t) if centred is None else centred
    products = np.subtract(err, np.mean(err), out=work)
    np.multiply(products, tc, out=products)
    return float(np.sum(products) / sum_tt)


def _centred_from_start(t: np.ndarray, work: np.ndarray) -> tuple[np.ndarray, float]:
    """centred_time(t - t[0]), the same values, made in place (work: an array like t to
    square in). Made per score, not held for every method of a log (a day's is 35 MB)."""
    tc = t - t[0]
    if tc.dtype != np.float64 or work.dtype != np.float64:     # centred_time's promotions
        return centred_time(tc)
    np.subtract(tc, np.mean(tc), out=tc)
    return tc, float(np.sum(np.multiply(tc, tc, out=work)))


def score(estimate: Estimate, log: Log) -> Metrics:
    """Metrics of the accumulated error (accumulated_error_deg). Three arrays of the log's
    length at a time: the error, the centred time and one to work in."""
    err = accumulated_error_deg(estimate, log)
    work = np.empty_like(err)
    longer = len(err) > 1 and log.t[-1] - log.t[0] > 0
    slope = drift_slope(log.t, err, _centred_from_start(log.t, work), work) if longer else 0.0
    return Metrics(final_abs_err_deg=float(abs(err[-1])),
                   max_abs_err_deg=float(np.max(np.abs(err, out=work))),
                   rms_err_deg=float(np.sqrt(np.mean(np.square(err, out=work)))),
                   drift_deg_per_h=float(slope * 3600.0))


def check_methods(names: list[str] | tuple[str, ...]) -> None:
    known = methods.known_names()
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown method(s) {', '.join(unknown)}; known: "
                         + ", ".join(known))


def run_methods(log: Log, profile: Profile,
                names: list[str] | tuple[str, ...] = DEFAULT_METHODS) -> dict[str, Estimate]:
    check_methods(names)
    with peers.shared(log):
        return {name: methods.run(name, log, profile) for name in names}


def evaluate(log: Log, profile: Profile,
             names: list[str] | tuple[str, ...] = DEFAULT_METHODS) -> dict[str, Metrics]:
    """Each method run and scored in turn: only one method's estimate is held at a time
    (a day's log is 4.3 M samples; an estimate with its extras about 0.2 GB)."""
    log.require_truth()
    check_methods(names)
    with peers.shared(log):
        return {name: score(_yaw_only(methods.run(name, log, profile)), log) for name in names}


def _yaw_only(estimate: Estimate) -> Estimate:
    """What score reads of an estimate: the rest is let go before scoring."""
    return Estimate(estimate.name, estimate.yaw_deg)


def evaluate_without_truth(log: Log, profile: Profile,
                           names: list[str] | tuple[str, ...] = DEFAULT_METHODS,
                           final_yaw_deg: float | None = None,
                           turns: int | None = None) -> dict[str, RealMetrics]:
    """A log without yaw_true (a real recording): per method the final yaw, the encoder
    heading, the closure error against a known end heading (final_yaw_deg plus `turns`
    whole turns, or the encoders' count of them: no_truth.end_heading) and the drift while
    still (host/compare/no_truth.py)."""
    check_methods(names)
    with peers.shared(log):
        encoder_yaw, spans = _no_truth_context(log, profile, None)
        end = _end(final_yaw_deg, encoder_yaw, turns, log.source)
        return {name: score_without_truth(methods.run(name, log, profile), log, profile,
                                          encoder_yaw, spans, end)
                for name in names}


def no_truth_end_heading(log: Log, profile: Profile, final_yaw_deg: float | None,
                         turns: int | None = None,
                         encoder: Estimate | None = None) -> EndHeading | None:
    """The end heading the closure errors of evaluate_without_truth are measured against
    (None without a final yaw), for what the commands print about it."""
    if final_yaw_deg is None:
        return None
    if not log.has_encoders:
        return _end(final_yaw_deg, None, turns, log.source)
    encoder = encoder or peers.encoder_only(log, profile)
    return _end(final_yaw_deg, _encoder_end(encoder), turns, log.source)


def _end(final_yaw_deg: float | None, encoder_yaw_deg: float | None,
         turns: int | None, source: str = "the log") -> EndHeading | None:
    if final_yaw_deg is None:
        if turns is not None:
            raise ValueError(f"turns = {turns}: the whole turns of an end heading; give the "
                             "heading too (--final-yaw DEG or --closed-loop)")
        return None
    if encoder_yaw_deg is None and turns is None:
        raise ValueError(f"{source} is gyro-only (no enc_left, enc_right columns): no "
                         "encoders count the whole turns the run made, so the end heading "
                         f"{final_yaw_deg:g} deg (known modulo 360) needs --turns N too "
                         "(counter-clockwise positive; --turns 0 for none)")
    return end_heading(final_yaw_deg, encoder_yaw_deg, turns)


def _encoder_end(encoder: Estimate) -> float:
    return float(np.asarray(encoder.extra["yaw_unwrapped_deg"])[-1])


NO_SPANS = StillSpans(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))


def _no_truth_context(log: Log, profile: Profile, encoder: Estimate | None
                      ) -> tuple[float | None, StillSpans]:
    """The encoder heading at the end and the still spans, shared by every method's score;
    a gyro-only log has neither (None, no span: the spans are the encoders' rests)."""
    if not log.has_encoders:
        return None, NO_SPANS
    encoder = encoder or peers.encoder_only(log, profile)
    spans = still_spans(log, profile.kit.sample_hz, skip_samples=profile.filter.calib_samples)
    return _encoder_end(encoder), spans


def score_all_without_truth(log: Log, profile: Profile, estimates: dict[str, Estimate],
                            final_yaw_deg: float | None = None,
                            turns: int | None = None) -> dict[str, RealMetrics]:
    """evaluate_without_truth's scores for estimates already made."""
    encoder_yaw, spans = _no_truth_context(log, profile, estimates.get("encoder"))
    end = _end(final_yaw_deg, encoder_yaw, turns, log.source)
    return {name: score_without_truth(est, log, profile, encoder_yaw, spans, end)
            for name, est in estimates.items()}


def _markdown_cell(text: str) -> str:
    """A cell for a markdown table: '|' would end the cell, so it is escaped."""
    return text.replace("|", "\\|")


def format_table(results: dict[str, Metrics], markdown: bool = False) -> str:
    head = ("method", "final |err| [deg]", "max |err| [deg]", "RMS err [deg]",
            "drift [deg/h]")
    rows = [(name, f"{m.final_abs_err_deg:.3f}", f"{m.max_abs_err_deg:.3f}",
             f"{m.rms_err_deg:.3f}", f"{m.drift_deg_per_h:+.2f}")
            for name, m in results.items()]
    if markdown:
        # Numbers right-aligned, as in the text table.
        lines = ["| " + " | ".join(map(_markdown_cell, head)) + " |",
                 "|---|" + "---:|" * (len(head) - 1)]
        lines += ["| " + " | ".join(map(_markdown_cell, r)) + " |" for r in rows]
        return "\n".join(lines)
    widths = [max(len(x[i]) for x in (head, *rows)) for i in range(len(head))]
    fmt = lambda r: "  ".join(c.ljust(w) if i == 0 else c.rjust(w)  # noqa: E731
                              for i, (c, w) in enumerate(zip(r, widths)))
    return "\n".join([fmt(head), fmt(tuple("-" * w for w in widths))] + [fmt(r) for r in rows])

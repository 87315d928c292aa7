"""The report a person reads: report.md's tables render as tables, and Fig. 9 draws each
method's dead-reckoned path beside the true one."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from yawkit.host.compare import evaluate, report, trajectory
from yawkit.host.estimate import Estimate, wrap_deg
from yawkit.host.logio import Log
from yawkit.host.sim.simulate import simulate

METHODS = ("raw", "hdr", "ehdr", "augmented", "fusion")
PIPE_NAME = "kit | firmware"    # a method name a table must survive
UNESCAPED_PIPE = re.compile(r"(?<!\\)\|")
SEPARATOR_CELL = re.compile(r"^\s*:?-{3,}:?\s*$")


def table_rows(text: str) -> list[list[list[str]]]:
    """Each markdown table in text as rows of cells, split as a GFM viewer splits them:
    on '|' not preceded by a backslash, the outer pipes dropped."""
    tables: list[list[list[str]]] = []
    current: list[list[str]] = []
    for line in text.splitlines() + [""]:
        stripped = line.strip()
        if stripped.startswith("|"):
            inner = stripped[1:-1] if stripped.endswith("|") and len(stripped) > 1 \
                else stripped[1:]
            current.append([cell.strip() for cell in UNESCAPED_PIPE.split(inner)])
        elif current:
            tables.append(current)
            current = []
    return tables


def test_table_parser_sees_an_unescaped_pipe():
    """The parser itself: today's header 'final |err|' splits into extra cells."""
    rows = table_rows("| a | final |err| |\n|---|---|\n| x | 1 |\n")[0]
    assert [len(r) for r in rows] == [4, 2, 2]
    rows = table_rows("| a | final \\|err\\| |\n|---|---|\n| x | 1 |\n")[0]
    assert [len(r) for r in rows] == [2, 2, 2]


@pytest.fixture(scope="module")
def cleaning(profile) -> Log:
    return simulate("cleaning", profile, duration_s=90.0, seed=1)


@pytest.fixture(scope="module")
def estimates(cleaning, profile) -> dict[str, Estimate]:
    found = evaluate.run_methods(cleaning, profile, METHODS)
    found[PIPE_NAME] = Estimate(PIPE_NAME, found["augmented"].yaw_deg)
    return found


@pytest.fixture(scope="module")
def written(cleaning, profile, estimates, tmp_path_factory) -> dict[str, Path]:
    return report.write_report(cleaning, profile, estimates,
                               tmp_path_factory.mktemp("report"), title="a | b")


def test_every_table_in_report_md_has_matching_cell_counts(written, estimates):
    tables = table_rows(written["report"].read_text())
    assert tables, "report.md has no table"
    for rows in tables:
        head, separator, *body = rows
        assert all(SEPARATOR_CELL.match(c) for c in separator), separator
        assert len(head) == len(separator), (head, separator)
        for row in body:
            assert len(row) == len(head), (head, row)
    metrics_table = tables[0]
    assert [c.replace("\\|", "|") for c in metrics_table[0]][1] == "final |err| [deg]"
    assert [row[0].replace("\\|", "|") for row in metrics_table[2:]] == list(estimates)


def test_paths_per_method_have_the_log_length(cleaning, profile, estimates):
    truth, paths = trajectory.trajectories(cleaning, profile, estimates)
    assert set(paths) == set(estimates)
    for track in (truth, *paths.values()):
        assert len(track) == len(cleaning) == len(track.y_m)
        assert np.all(np.isfinite(track.x_m)) and np.all(np.isfinite(track.y_m))
    # Every method starts where the truth starts.
    for track in paths.values():
        assert (track.x_m[0], track.y_m[0]) == (truth.x_m[0], truth.y_m[0])


def test_true_yaw_and_encoder_distance_retrace_the_simulated_path(cleaning, profile):
    """Dead reckoning with the true yaw follows the simulator's own path to within the
    encoders' slip and quantisation: centimetres over tens of metres."""
    distance = trajectory.distance_per_sample_m(cleaning, profile)
    start = (float(cleaning.extra["x_true"][0]), float(cleaning.extra["y_true"][0]))
    track = trajectory.dead_reckon(distance, cleaning.require_truth(), start)
    driven = float(np.sum(np.abs(distance)))
    assert driven > 5.0
    deviation = np.hypot(track.x_m - cleaning.extra["x_true"],
                         track.y_m - cleaning.extra["y_true"])
    assert np.max(deviation) < 0.05


def square_loop(profile, side_m: float = 1.0) -> Log:
    """Drive side_m, turn +90 deg on the spot, four times: ticks and true yaw built here,
    no x_true, so that the true path itself comes from dead reckoning."""
    hz = profile.kit.sample_hz
    drive = np.full(int(side_m / 0.2 * hz), 0.2 / hz)           # 0.2 m/s
    turn = np.full(2 * hz, 45.0 / hz)                           # 45 deg/s for 2 s
    step_m = np.concatenate([np.zeros(hz)] + [np.concatenate([drive, 0 * turn])] * 4)
    step_deg = np.concatenate([np.zeros(hz)] + [np.concatenate([0 * drive, turn])] * 4)
    yaw = np.cumsum(step_deg)
    half_base = profile.encoders.wheelbase_m / 2
    travel = np.cumsum(step_m)
    tick = profile.tick_length_m
    left = np.floor((travel - np.radians(yaw) * half_base) / tick).astype(np.int64)
    right = np.floor((travel + np.radians(yaw) * half_base) / tick).astype(np.int64)
    n = len(yaw)
    return Log(t=np.arange(n) / hz, gyro_z=np.zeros(n, dtype=np.int64), enc_left=left,
               enc_right=right, yaw_true=np.asarray(wrap_deg(yaw)))


def test_a_closed_loop_closes_and_a_turned_heading_turns_the_path(profile):
    log = square_loop(profile)
    truth = trajectory.true_path(log, profile)
    assert truth.x_m[0] == truth.y_m[0] == 0.0
    # Back at the start, after a 1 m x 1 m square counter-clockwise (yaw CCW from x).
    assert np.hypot(truth.x_m[-1], truth.y_m[-1]) < 0.005
    assert np.ptp(truth.x_m) == pytest.approx(1.0, abs=0.005)
    assert np.ptp(truth.y_m) == pytest.approx(1.0, abs=0.005)
    assert np.min(truth.y_m) > -0.005
    # A method whose yaw is 90 deg ahead drives the same square turned by 90 deg.
    ahead = Estimate("ahead", np.asarray(wrap_deg(log.require_truth() + 90.0)))
    _, paths = trajectory.trajectories(log, profile, {"ahead": ahead})
    np.testing.assert_allclose(paths["ahead"].x_m, -truth.y_m, atol=1e-9)
    np.testing.assert_allclose(paths["ahead"].y_m, truth.x_m, atol=1e-9)


def test_fig9_is_written_and_in_the_report(written):
    fig = written["fig_trajectory"]
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"]({fig.name})" in written["report"].read_text()


def test_a_turn_on_the_spot_has_no_fig9(profile, tmp_path):
    log = simulate("ratetable", profile, duration_s=30.0, seed=1)
    estimates = evaluate.run_methods(log, profile, ("augmented",))
    out = report.write_report(log, profile, estimates, tmp_path)
    assert "fig_trajectory" not in out and not (tmp_path / "fig9_trajectory.png").exists()
    assert "No Fig. 9" in out["report"].read_text()


def test_writing_the_report_does_not_load_pyplot(tmp_path):
    """Figures through Figure + the Agg canvas: pyplot would pick a backend for the whole
    process (yawkit monitor --plot needs an interactive one)."""
    code = ("import sys\n"
            "from yawkit.host.compare import evaluate, report\n"
            "from yawkit.host.sim.simulate import simulate\n"
            "from yawkit.host.spec import profile\n"
            "p = profile.default()\n"
            "log = simulate('cleaning', p, duration_s=20.0, seed=1)\n"
            "out = report.write_report(log, p, evaluate.run_methods(log, p, ('augmented',)),"
            " sys.argv[1])\n"
            "assert 'fig_trajectory' in out\n"
            "print('matplotlib.pyplot' in sys.modules)\n")
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True,
                          text=True, check=True)
    assert done.stdout.strip() == "False"


def test_the_zaru_bias_figure_is_drawn_with_its_band_and_markers(tmp_path):
    from yawkit.host.compare import evaluate
    from yawkit.host.compare.report import write_report
    from yawkit.host.spec import profile as profile_mod

    log = simulate("bounce", profile_mod.default(), duration_s=120, seed=5)
    estimates = evaluate.run_methods(log, log.profile, ("zaru", "augmented"))
    assert estimates["zaru"].extra["fused"].any()
    written = write_report(log, log.profile, estimates, tmp_path)
    png = written["fig_zaru_bias"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "zaru_bias.png" in written["report"].read_text()


# ------------------------------------------------------------- readable figures (issue 19)
def _rgb(color: str) -> np.ndarray:
    from matplotlib.colors import to_rgb
    return np.array(to_rgb(color))


def test_every_method_has_its_own_colour_and_hdr_ehdr_differ_in_style():
    from yawkit.host.compare import methods

    names = sorted({*methods.known_names(), "kit"})
    colours = {name: report.color_of(name) for name in names}
    assert set(names) <= set(report.COLORS)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            distance = float(np.linalg.norm(_rgb(colours[a]) - _rgb(colours[b])))
            assert distance > 0.15, (a, b, colours[a], colours[b])
    assert report.color_of("kit (firmware)") == report.color_of("kit") != report.color_of("zaru")
    assert report._style("hdr").get("ls", "-") != report._style("ehdr").get("ls", "-")


def test_panels_hold_at_most_max_curves_and_every_name_once():
    names = [*evaluate.DEFAULT_METHODS, "kit", "augmented-fixed", "known-bias", "mine", "yours"]
    found = report.panels(names)
    assert all(1 <= len(members) <= report.MAX_CURVES for _, members in found)
    flat = [n for _, members in found for n in members]
    assert sorted(flat) == sorted(names)
    titles = [title for title, _ in found]
    assert titles[0].startswith("this project's") and any("paper" in t for t in titles)


def _method_lines(ax) -> list[str]:
    return [line.get_label() for line in ax.lines
            if not line.get_label().startswith("_") and line.get_label() not in ("true", "start")]


def test_no_panel_of_the_default_report_draws_more_than_max_curves(profile, tmp_path,
                                                                     monkeypatch):
    log = simulate("cleaning", profile, duration_s=40.0, seed=1)
    seen: dict[str, list[list[str]]] = {}
    real_save = report._save

    def save(fig, path):
        seen[path.name] = [_method_lines(ax) for ax in fig.axes]
        return real_save(fig, path)

    monkeypatch.setattr(report, "_save", save)
    report.make_report(log, profile, report.run_one_at_a_time(log, profile,
                                                              evaluate.DEFAULT_METHODS),
                       tmp_path)
    assert {"fig6_rate_bias_yaw.png", "fig10_yaw_error.png", "fig9_trajectory.png"} <= set(seen)
    for name, axes in seen.items():
        for labels in axes:
            assert len(labels) <= report.MAX_CURVES, (name, labels)
    # every default method is drawn somewhere in fig10's error panels
    drawn = {label for labels in seen["fig10_yaw_error.png"] for label in labels}
    assert set(evaluate.DEFAULT_METHODS) <= drawn


def _sk(name: str, err: np.ndarray) -> report.Sketch:
    t = np.arange(len(err), dtype=float)
    return report.Sketch(name, report.Line(t, err), error=report.Line(t, err),
                         max_abs_err_deg=float(np.max(np.abs(err))))


def test_an_error_panel_is_scaled_on_its_good_methods_and_names_the_rest():
    ramp = np.linspace(0, 1, 50)
    members = [_sk("zaru", 3 * ramp), _sk("augmented", -8 * ramp), _sk("raw", 500 * ramp)]
    (low, high), off = report.error_scale(members)
    assert [s.name for s in off] == ["raw"]
    assert low < -8 <= -7 and 3 < high < 20


def test_one_method_at_a_time_gives_the_same_table_and_lets_each_estimate_go(
        cleaning, profile, estimates, tmp_path):
    import gc
    import weakref

    names = ("raw", "augmented", "zaru")
    alive_when_next: list[int] = []
    refs: list[weakref.ref] = []

    def one_at_a_time():
        for name, est in report.run_one_at_a_time(cleaning, profile, names):
            gc.collect()
            alive_when_next.append(sum(r() is not None for r in refs))
            refs.append(weakref.ref(est))
            yield name, est
            del est

    made = report.make_report(cleaning, profile, one_at_a_time(), tmp_path)
    assert alive_when_next == [0, 0, 0]
    held = {n: estimates[n] for n in names if n in estimates}
    held.update(evaluate.run_methods(cleaning, profile, ("zaru",)))
    expected = evaluate.format_table({n: evaluate.score(held[n], cleaning) for n in names},
                                     markdown=True)
    assert made.table(markdown=True) == expected
    assert expected in made.written["report"].read_text()


def test_the_header_lists_each_shown_methods_own_parameters(cleaning, profile, tmp_path):
    assert profile.filter.method == "gyro-odometry"
    out = report.write_report(cleaning, profile, evaluate.run_methods(cleaning, profile,
                                                                      ("gyro-odometry", "hdr")),
                              tmp_path)
    header = out["report"].read_text().split("## Quantitative")[0]
    assert "theta" not in header.splitlines()[2]          # the Log/Profile line
    assert "the kit's method: `gyro-odometry`" in header
    f = profile.filter
    assert "`gyro-odometry` at the profile's" in header
    assert f"odo_halt_samples {f.odo_halt_samples}" in header
    assert "augmented" not in header                       # not shown, not listed
    own_part = header.split("`gyro-odometry`")[1].split(";")[0]
    assert "theta_dps" not in own_part and "i_c_dps" not in own_part
    assert "zaru_" not in own_part

"""`yawkit tune`: a user tunes a method on their own runs with a known end heading.

Short simulated cleaning runs stand in for the user's recordings: written without their
truth columns (yaw_true, bias_true: a real log has none), each with its true end heading
(modulo 360, with its whole turns) in a manifest, and the simulator's reference robot as
the user's profile. Quick grids keep the whole file to seconds.
"""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from yawkit.host import logio
from yawkit.host.cli import main as cli
from yawkit.host.compare import user_tune
from yawkit.host.compare.grids import GRIDS
from yawkit.host.estimate import wrap_deg
from yawkit.host.exitcodes import BAD_INPUT, FAILED, OK
from yawkit.host.sim.simulate import simulate
from yawkit.host.spec import profile as profile_mod

SEEDS = (1, 2, 3)
DURATION_S = 90.0


@pytest.fixture(scope="module")
def user_runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with run1..3.csv (no truth columns), runs.toml (each run's true end
    heading) and robot.toml (the profile they were simulated with, a comment on top)."""
    folder = tmp_path_factory.mktemp("user_runs")
    prof = profile_mod.default()
    (folder / "robot.toml").write_text("# my robot: the simulator's reference kit\n"
                                       + prof.to_toml())
    manifest = []
    for seed in SEEDS:
        log = simulate("cleaning", prof, duration_s=DURATION_S, seed=seed)
        assert log.yaw_true is not None
        true_end = float(np.degrees(np.unwrap(np.radians(log.yaw_true)))[-1])
        base = float(wrap_deg(true_end))
        turns = int(round((true_end - base) / 360.0))
        plain = logio.Log(t=log.t, gyro_z=log.gyro_z, enc_left=log.enc_left,
                          enc_right=log.enc_right, temp=log.temp)
        logio.write(folder / f"run{seed}.csv", plain)
        manifest.append(f'[[run]]\nlog = "run{seed}.csv"\nfinal_yaw = {base:.4f}\n'
                        f"turns = {turns}\n")
    (folder / "runs.toml").write_text("\n".join(manifest))
    return folder


def _tune(folder: Path, *extra: str) -> int:
    return cli.main(["tune", "--runs", str(folder / "runs.toml"),
                     "--profile", str(folder / "robot.toml"), "--quick", *extra])


def test_the_benchmark_and_the_command_search_the_same_grids():
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import tune as benchmark_tune

    assert benchmark_tune.GRIDS is GRIDS
    assert set(user_tune.tunable()) == set(GRIDS)


def test_the_tuned_closure_error_is_no_worse_and_the_profile_names_the_new_values(
        user_runs: Path, capsys: pytest.CaptureFixture[str]):
    out = user_runs / "tuned.toml"
    status = _tune(user_runs, "-o", str(out), "--accept-one-run")
    captured = capsys.readouterr()
    assert status == OK, captured.err
    # the per-run table and the RMS row, before and after
    rms_row = next(line for line in captured.out.splitlines() if line.strip().startswith("RMS"))
    before, after = (float(x) for x in rms_row.split()[1:3])
    assert after <= before
    for seed in SEEDS:
        assert f"run{seed}.csv" in captured.out
    assert "evaluations" in captured.err and "best closure RMS" in captured.err
    # the profile written loads, and carries the tuned values
    text = out.read_text()
    assert text.startswith(user_tune.TUNED_MARK)
    assert "# my robot" in text                       # the given profile's text, kept
    tuned = profile_mod.load(out)
    assert tuned.filter.method == "gyro-odometry"
    changed = [line for line in captured.out.splitlines() if line.startswith("changed")]
    assert changed, captured.out
    data = tomllib.loads(text)["filter"]
    start = profile_mod.default().to_dict()["filter"]
    moved = {k for k in GRIDS["gyro-odometry"] if data[k] != start[k]}
    assert moved and all(k in changed[0] for k in moved)
    assert all(getattr(tuned.filter, k) == data[k] for k in moved)


def test_the_library_result_is_never_worse_than_the_start(user_runs: Path):
    prof = profile_mod.load(user_runs / "robot.toml")
    runs = []
    for seed in SEEDS[:2]:
        log = logio.read(user_runs / f"run{seed}.csv", sample_hz=prof.kit.sample_hz)
        spec = tomllib.loads((user_runs / "runs.toml").read_text())["run"][seed - 1]
        runs.append(user_tune.make_run(f"run{seed}", log, prof, spec["final_yaw"],
                                       spec["turns"]))
    grid = user_tune.grid_for("hdr", quick=True)
    result = user_tune.tune("hdr", runs, prof, grid, passes=1, quiet=True)
    assert result.rms_after <= result.rms_before
    assert result.evaluations == 1 + sum(len(v) - (result.start[k] in v) for k, v in grid.items())
    assert np.all(np.isfinite(result.after_deg))


def test_tuned_values_land_in_the_profile_text_with_its_comments():
    text = profile_mod.packaged_text("kit")
    values = user_tune.filter_values("augmented-paper", {"i_c_dps": 0.003, "c2": 0.3})
    new = user_tune.tune_profile_text(text, values, f"{user_tune.TUNED_MARK} (test)")
    prof = user_tune.check_written(new, values, "test.toml")
    assert prof.filter.method == "augmented" and prof.filter.temp_comp is False
    assert prof.filter.i_c_dps == 0.003
    line = next(x for x in new.splitlines() if x.startswith("i_c_dps"))
    old = next(x for x in text.splitlines() if x.startswith("i_c_dps"))
    assert line.index("#") == old.index("#") and line.split("#")[1] == old.split("#")[1]
    # a key the file has no line for goes at the end of [filter]; a second tuning's
    # header replaces the first's
    again = user_tune.tune_profile_text(new, {"odo_scrub_frac": 0.003},
                                        f"{user_tune.TUNED_MARK} (again)")
    assert again.count(user_tune.TUNED_MARK) == 1
    assert tomllib.loads(again)["filter"]["odo_scrub_frac"] == 0.003
    assert len(again.splitlines()) == len(new.splitlines()) + 1


def test_one_run_is_refused(user_runs: Path, capsys: pytest.CaptureFixture[str]):
    status = cli.main(["tune", str(user_runs / "run1.csv"), "--final-yaw", "90",
                       "--profile", str(user_runs / "robot.toml"), "--quick"])
    err = capsys.readouterr().err
    assert status == BAD_INPUT
    assert "run1.csv: one run" in err and "at least 2 runs" in err


def test_logs_without_an_end_heading_are_refused(user_runs: Path,
                                                 capsys: pytest.CaptureFixture[str]):
    status = cli.main(["tune", str(user_runs / "run1.csv"), str(user_runs / "run2.csv"),
                       "--profile", str(user_runs / "robot.toml")])
    err = capsys.readouterr().err
    assert status == BAD_INPUT and "no known end heading" in err and "--final-yaw" in err
    # a manifest's run without final_yaw: the file, the run and the key named
    manifest = user_runs / "bad_runs.toml"
    manifest.write_text('[[run]]\nlog = "run1.csv"\nfinal_yaw = 90\n\n'
                        '[[run]]\nlog = "run2.csv"\nturns = 2\n')
    status = cli.main(["tune", "--runs", str(manifest), "--profile",
                       str(user_runs / "robot.toml")])
    err = capsys.readouterr().err
    assert status == BAD_INPUT
    assert f"{manifest}: run 2 (run2.csv): no final_yaw" in err


def test_other_bad_inputs_say_what_and_where(user_runs: Path,
                                             capsys: pytest.CaptureFixture[str]):
    manifest = user_runs / "typo_runs.toml"
    manifest.write_text('[[run]]\nlog = "run1.csv"\nfinal_yaw = 0\nturn = 2\n')
    assert cli.main(["tune", "--runs", str(manifest)]) == BAD_INPUT
    assert "run 1 (run1.csv): unknown key(s) turn" in capsys.readouterr().err
    assert _tune(user_runs, "--method", "fusion", "-o", str(user_runs / "f.toml")) == BAD_INPUT
    assert "fusion is not a [filter] method the kit runs" in capsys.readouterr().err
    assert _tune(user_runs, "--params", "no_such_key") == BAD_INPUT
    assert "gyro-odometry has no tuning grid for no_such_key" in capsys.readouterr().err
    missing = user_runs / "missing_runs.toml"
    missing.write_text('[[run]]\nlog = "gone.csv"\nfinal_yaw = 0\n\n'
                       '[[run]]\nlog = "run1.csv"\nfinal_yaw = 0\n')
    assert cli.main(["tune", "--runs", str(missing)]) == BAD_INPUT
    assert "gone.csv: no such log" in capsys.readouterr().err
    robot = user_runs / "robot.toml"
    assert _tune(user_runs, "-o", str(robot)) == BAD_INPUT
    assert "is the input profile; pass --force" in capsys.readouterr().err


def test_a_peer_prints_its_values(user_runs: Path, capsys: pytest.CaptureFixture[str]):
    assert _tune(user_runs, "--method", "fusion") == OK
    out = capsys.readouterr().out
    assert "tuned values (fusion): stationary_threshold_dps = " in out


def test_an_improvement_on_one_run_is_not_written(tmp_path: Path):
    result = user_tune.Result("hdr", {"i_c_dps": 0.001}, {"i_c_dps": 0.003},
                              before_deg=np.array([5.0, 1.0, -1.0]),
                              after_deg=np.array([0.5, 1.2, -1.1]), evaluations=5)
    rests, _ = user_tune.guard(result, ["a.csv", "b.csv", "c.csv"])
    assert rests is not None and "a.csv" in rests
    spread = user_tune.Result("hdr", {"i_c_dps": 0.001}, {"i_c_dps": 0.003},
                              before_deg=np.array([5.0, 3.0, -4.0]),
                              after_deg=np.array([1.0, 1.0, -2.0]), evaluations=5)
    assert user_tune.guard(spread, ["a.csv", "b.csv", "c.csv"])[0] is None
    worse = user_tune.Result("hdr", {"i_c_dps": 0.001}, {"i_c_dps": 0.003},
                             before_deg=np.array([5.0, 3.0, 0.1]),
                             after_deg=np.array([1.0, 1.0, -2.0]), evaluations=5)
    assert any("c.csv" in w for w in user_tune.guard(worse, ["a.csv", "b.csv", "c.csv"])[1])


def test_the_command_refuses_to_write_a_one_run_gain(user_runs: Path, monkeypatch,
                                                     capsys: pytest.CaptureFixture[str]):
    def one_run(result, labels):
        return "the improvement rests on one run, run1.csv", []

    monkeypatch.setattr(user_tune, "guard", one_run)
    out = user_runs / "refused.toml"
    assert _tune(user_runs, "--params", "odo_halt_samples", "-o", str(out)) == FAILED
    assert not out.exists()
    assert "--accept-one-run" in capsys.readouterr().err


def test_grids_thin_for_quick():
    for name, grid in GRIDS.items():
        quick = user_tune.grid_for(name, quick=True)
        assert quick.keys() == grid.keys()
        for key, values in quick.items():
            assert values[0] == grid[key][0] and values[-1] == grid[key][-1]
            assert len(values) <= user_tune.QUICK_POINTS
            assert all(v in grid[key] or (isinstance(v, float) and math.isinf(v))
                       for v in values)

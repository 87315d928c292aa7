"""benchmarks/host_scale.py's logic: a --quick run on tiny logs (its table, the targets it
prints, its exit status consistent with them), the target rules on made-up measurements,
and the synthesised recording (its frames are host/kit/frames.py's, verify finds it
bit-identical). Nothing here asserts a time: the speed targets are the benchmark's."""
from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from yawkit.host.kit import frames as fr
from yawkit.host.kit.verify import verify
from yawkit.host.sim import simulate
from yawkit.host.spec import profile as profile_mod

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "host_scale.py"


@pytest.fixture(scope="module")
def hs():
    spec = importlib.util.spec_from_file_location("host_scale", BENCH)
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    sys.modules["host_scale"] = module
    spec.loader.exec_module(module)
    return module


def test_quick_run_prints_the_table_and_the_targets(tmp_path):
    result = subprocess.run([sys.executable, str(BENCH), "--quick", "--durations", "8,16",
                             "--work", str(tmp_path)], capture_output=True, text=True,
                            timeout=900)
    out = result.stdout
    assert "quick: a smoke run" in out
    for task in ("simulate", "evaluate", "report", "verify"):
        for log in ("8 s", "16 s"):
            assert re.search(rf"^{task}\s+{log}\s+\d+\s+[\d.]+", out, re.M), (task, log, out)
    assert "inside evaluate, 16 s log (800 samples):" in out
    for name in ("raw", "zaru", "augmented-fixed", "fusion", "known-bias"):
        assert re.search(rf"^{re.escape(name)}\s+[\d.]+\s+[\d.]+", out, re.M), name
    assert "fusion (imufusion, one library call per sample) takes" in out
    lines = re.findall(r"^  \[(met|MISSED)\] (.*)$", out, re.M)
    texts = [text for _, text in lines]
    for start in ("simulate of the 16 s log: peak", "evaluate of the 16 s log: peak",
                  "verify of the 16 s log: peak", "report of the 16 s log: peak",
                  "evaluate, all methods, 16 s:",
                  "zaru inside evaluate:", "augmented-fixed inside evaluate:"):
        assert any(t.startswith(start) for t in texts), (start, out)
    missed = [text for verdict, text in lines if verdict == "MISSED"]
    assert "failed:" not in out, out          # the recording verifies, every command runs
    assert result.returncode == (1 if missed else 0), (result.returncode, out, result.stderr)
    if missed:
        assert "missed: " in out
    assert not list(tmp_path.glob("*.csv")) and not list(tmp_path.glob("*.bin"))


def test_tasks_measure_only_those_named(hs, tmp_path, capsys):
    import argparse

    p = argparse.ArgumentParser()
    assert hs._tasks(p, "report") == ("simulate", "report")
    assert hs._tasks(p, "verify, evaluate") == ("simulate", "evaluate", "verify")
    with pytest.raises(SystemExit):
        hs._tasks(p, "report,bogus")
    assert "--tasks: unknown bogus" in capsys.readouterr().err
    # a day's report alone is `--durations 86400 --tasks report`; here a smoke run
    result = subprocess.run([sys.executable, str(BENCH), "--quick", "--durations", "8",
                             "--tasks", "report", "--work", str(tmp_path)],
                            capture_output=True, text=True, timeout=600)
    out = result.stdout
    assert "tasks simulate, report" in out
    assert re.search(r"^report\s+8 s\s+\d+", out, re.M), out
    assert not re.search(r"^(evaluate|verify)\s", out, re.M), out
    verdicts = re.findall(r"^  \[(met|MISSED)\] (\w+) of the 8 s log: peak \d+ MB, target <= "
                          r"1000 MB", out, re.M)
    assert [task for _, task in verdicts] == ["simulate", "report"], out
    missed = any(v == "MISSED" for v, _ in verdicts)
    assert result.returncode == (1 if missed else 0), (result.returncode, out, result.stderr)


def test_target_rules(hs):
    n = 4_320_000
    day = hs.DAY_S
    runs = [hs.Run("simulate", 300.0, 15000, 1.0, 80 * 10 ** 6, 0),
            hs.Run("simulate", day, n, 60.0, 900 * 10 ** 6, 0),
            hs.Run("evaluate", day, n, n / 500_000, 1_100 * 10 ** 6, 0),
            hs.Run("verify", day, n, 100.0, 200 * 10 ** 6, 1, "not bit-identical")]
    inside = {day: {"methods": {"raw": {"run_s": 0.5, "score_s": 0.1},
                                "zaru": {"run_s": 5.0, "score_s": 0.1},
                                "fusion": {"run_s": 9.0, "score_s": 0.1}},
                    "phases": {}}}
    verdicts = {t.name: t.met for t in hs.targets(runs, inside)}
    assert verdicts == {"simulate peak memory": True, "evaluate peak memory": False,
                        "verify peak memory": False,    # within 1 GB, but not identical
                        "evaluate speed": True, "raw speed": True, "zaru speed": False}
    text = hs.table(runs)
    assert re.search(r"^simulate\s+24 h\s+4320000\s+60\.00\s+60\.0\s+900\s+11\.25", text, re.M)
    assert "not bit-identical" in text
    assert "fusion" in hs.peers_note(n, runs, inside)


def test_synthesised_recording_is_the_kits_frames_and_verifies(hs, tmp_path):
    prof = profile_mod.default()
    csv = tmp_path / "run.csv"
    stream = simulate.simulate_to_csv(csv, "rows", prof, duration_s=30, seed=2)
    kit = tmp_path / "run.kit.toml"
    kit.write_text(simulate.kit_toml(stream))
    rec = tmp_path / "run.bin"
    assert hs.synthesise_recording(csv, kit, rec) == len(stream) + 1
    data = rec.read_bytes()
    assert len(data) == (len(stream) + 1) * fr.sample_frame_bytes(prof.filter.method)
    decoded = fr.decode_frames(data)
    assert all(f.has_sd == fr.method_has_sd(prof.filter.method) for f in decoded)
    assert decoded[0].kit_flags == fr.KIT_BOOT | fr.KIT_NO_SAMPLE | fr.KIT_SENSOR_MISSING
    assert [f.seq for f in decoded] == list(range(len(stream) + 1))
    result = verify(rec, profile_mod.load(kit))
    assert result.identical and result.result.steps == len(stream)
    # the vectorised encoder on drawn fields, against the frame encoder
    rng = np.random.default_rng(5)
    fields = {"seq": rng.integers(0, 2 ** 32, 50), "kit_flags": rng.integers(0, 256, 50),
              "gyro_z": rng.integers(-32768, 32768, 50), "temp": rng.integers(-32768, 32768, 50),
              "d_left": rng.integers(-32768, 32768, 50),
              "d_right": rng.integers(-32768, 32768, 50),
              "yaw_bam": rng.integers(0, 2 ** 32, 50),
              "bias_q": rng.integers(-2 ** 31, 2 ** 31, 50),
              "manoeuvre": rng.integers(0, 3, 50), "filter_flags": rng.integers(0, 256, 50)}
    data = hs.encode_samples(fields)
    for i in range(50):
        frame = fr.SampleFrame(**{k: int(v[i]) for k, v in fields.items()})
        size = fr.SAMPLE_FRAME_SIZE
        assert data[i * size:(i + 1) * size] == fr.encode_frame(fr.TYPE_SAMPLE,
                                                                 frame.payload())

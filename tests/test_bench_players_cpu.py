"""bench/bench_players_cpu.py: a measurement's figures add up, the same code plays the
same match (digest), and bad input is one line with exit 2."""
import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("bench_players_cpu", ROOT / "bench" / "bench_players_cpu.py")
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)


def test_paired_runs_of_one_tree_play_the_same_match(tmp_path, capsys):
    out = tmp_path / "cpu.json"
    assert bench.main(["--points", "2", "--max-time", "1.5", "--against", str(ROOT), "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["schema"] == "bench_players_cpu" and doc["schema_version"] == 1
    a, b = doc["runs"]
    assert a["digest"] == b["digest"] and doc["summary"]["same_match"] is True
    for run in (a, b):
        cpu = run["cpu_s"]
        assert run["control_steps"] >= 40 and run["strokes"] >= 2      # 1.5 s at 30 Hz, both points served
        assert 0 < cpu["mujoco"] <= cpu["world"] <= cpu["total"] and 0 < cpu["players"] <= cpu["total"]
        assert cpu["players"] + cpu["world"] <= cpu["total"] * 1.05
        assert 0 < cpu["predict"] < cpu["players"]
        assert run["mujoco_timed"]


def test_bad_input_is_one_line(tmp_path, capsys):
    assert bench.main(["--points", "0"]) == 2
    assert bench.main(["--against", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "not a code tree" in err[1]

"""bench/bench_strategy_physics.py: refuses a folder that is not a run, or a run without the cells' checkpoints."""
import importlib.util
import json
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("bench_strategy_physics", ROOT / "bench/bench_strategy_physics.py")
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)


def test_bad_runs_are_one_line(tmp_path, capsys):
    assert bench.run_main(bench.main, [str(tmp_path)]) == 2
    assert "run.json: not found" in capsys.readouterr().err
    cfg = yaml.safe_load(open(ROOT / "configs/strategy_tiny.yaml"))
    (tmp_path / "run.json").write_text(json.dumps({"config": cfg, "stroke_model": "s.json",
                                                   "checkpoints": {"competition_vs_random_iter2": "c.json"}}))
    assert bench.run_main(bench.main, [str(tmp_path), "--rows", "iteration_0", "Ours_vs_PPO"]) == 2
    err = capsys.readouterr().err
    assert "competition_vs_random_iter0" in err and "competition_vs_random_ppo" in err


def test_cooperation_rows_and_their_checkpoints(tmp_path, capsys):
    cfg = yaml.safe_load(open(ROOT / "configs/strategy_tiny.yaml"))
    (tmp_path / "run.json").write_text(json.dumps({"config": cfg, "stroke_model": "s.json",
                                                   "checkpoints": {"cooperation_vs_random_iter0": "c.json"}}))
    # a competition row with --mode cooperation, and the reverse, are refused with the mode's rows named
    assert bench.run_main(bench.main, [str(tmp_path), "--mode", "cooperation", "--rows", "PPO"]) == 2
    err = capsys.readouterr().err
    assert "PPO" in err and "self_N" in err and len(err.strip().splitlines()) == 1
    assert bench.run_main(bench.main, [str(tmp_path), "--rows", "self_0"]) == 2
    assert "self_0" in capsys.readouterr().err
    assert bench.run_main(bench.main, [str(tmp_path), "--mode", "cooperation", "--max-time", "0"]) == 2
    assert "--max-time" in capsys.readouterr().err
    # every missing checkpoint of the rows asked for is named
    assert bench.run_main(bench.main, [str(tmp_path), "--mode", "cooperation"]) == 2
    err = capsys.readouterr().err
    assert "cooperation_vs_random_iter2" in err and "cooperation_vs_video_iter0" in err
    assert "cooperation_vs_video_iter2" in err and "cooperation_vs_random_iter0," not in err


def test_cooperation_keys():
    keys = bench.cooperation_keys(["iteration_0", "iteration_N", "self_0", "self_N"], 5)
    assert keys == {"iteration_0": ("cooperation_vs_random_iter0", None),
                    "iteration_N": ("cooperation_vs_random_iter5", None),
                    "self_0": ("cooperation_vs_video_iter0", "cooperation_vs_video_iter0"),
                    "self_N": ("cooperation_vs_video_iter5", "cooperation_vs_video_iter5")}


def test_stroke_logs_need_an_npz_name_in_either_mode(tmp_path, capsys):
    for argv in (["--strokes", str(tmp_path / "s.txt")], ["--mode", "cooperation", "--strokes", str(tmp_path / "s.txt")]):
        assert bench.run_main(bench.main, [str(tmp_path), *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert "--strokes" in err and "ending in .npz" in err and len(err.splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_competition_stroke_logs_need_the_runs_stroke_model(tmp_path, capsys):
    cfg = yaml.safe_load(open(ROOT / "configs/strategy_tiny.yaml"))
    (tmp_path / "run.json").write_text(json.dumps({"config": cfg, "stroke_model": "s.json",
                                                   "checkpoints": {"competition_vs_random_iter0": "c.json"}}))
    assert bench.run_main(bench.main, [str(tmp_path), "--rows", "iteration_0", "--strokes",
                                       str(tmp_path / "s.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert "s.json" in err and len(err.splitlines()) == 1

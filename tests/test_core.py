import logging
import os
from pathlib import Path

import pytest

from core import log, paths
from data_schemas import base


def test_data_root_follows_env(monkeypatch, tmp_path):
    monkeypatch.setenv("TT_DATA", str(tmp_path / "d"))
    assert paths.stage_dir("segments") == (tmp_path / "d" / "segments").resolve()
    assert not paths.stage_dir("segments").exists()
    assert paths.stage_dir("segments", create=True).is_dir()
    with pytest.raises(KeyError, match="unknown stage"):
        paths.stage_dir("nope")


def test_default_data_root_is_repo_data(monkeypatch):
    monkeypatch.delenv("TT_DATA", raising=False)
    assert paths.data_root() == (paths.REPO_ROOT / "data").resolve()


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.bin"
    base.atomic_write_bytes(target, b"first")

    def broken(tmp: Path) -> None:
        tmp.write_bytes(b"half")
        raise RuntimeError("writer died")

    with pytest.raises(RuntimeError):
        base.atomic_write_with(target, broken)
    assert target.read_bytes() == b"first"  # the old file survives, untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]  # no temp file left


def test_sha256_and_code_version(tmp_path):
    f = tmp_path / "x"
    f.write_bytes(b"abc")
    assert base.sha256_file(f) == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    assert base.input_record(f) == {"path": str(f), "sha256": base.sha256_file(f)}
    assert base.code_version().startswith("0.1.0")


def test_logging_and_progress(monkeypatch, capsys):
    monkeypatch.setenv("TT_LOG_LEVEL", "WARNING")
    log.setup_logging(0)
    assert logging.getLogger().level == logging.WARNING
    monkeypatch.setenv("TT_PROGRESS", "0")
    assert list(log.progress(range(3), desc="x")) == [0, 1, 2]

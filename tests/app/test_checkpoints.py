"""Checkpoint retention keeps the newest K, the best and the protected one; result files are atomic."""

from __future__ import annotations

import json
import math
import os

import pytest

from app.checkpoints import CheckpointKeeper, write_json_atomic


def _ckpt(tmp_path, i: int):
    path = tmp_path / f"iter_{i:06d}"
    path.mkdir()
    (path / "state").write_text("x")
    return path


def test_keeps_the_newest_and_the_best(tmp_path):
    keeper = CheckpointKeeper(keep=2)
    returns = [1.0, 9.0, math.nan, 3.0, 2.0, 4.0]
    for i, r in enumerate(returns):
        keeper.add(_ckpt(tmp_path, i), r)
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == ["iter_000001", "iter_000004", "iter_000005"]  # best (9.0) and the newest two
    assert keeper.best() == tmp_path / "iter_000001"


def test_the_resumed_checkpoint_is_never_deleted(tmp_path):
    resumed = _ckpt(tmp_path, 0)
    keeper = CheckpointKeeper(keep=1, protected=resumed)
    keeper.add(resumed, 0.0)
    for i in range(1, 4):
        keeper.add(_ckpt(tmp_path, i), float(i))
    assert resumed.is_dir() and sorted(p.name for p in tmp_path.iterdir()) == ["iter_000000", "iter_000003"]


def test_keep_must_be_positive():
    with pytest.raises(ValueError, match="keep = 0"):
        CheckpointKeeper(keep=0)


def test_result_file_is_replaced_whole_or_not_at_all(tmp_path, monkeypatch):
    path = tmp_path / "result.json"
    write_json_atomic(path, {"a": 1})

    def fail(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", fail)
    with pytest.raises(OSError, match="No space"):
        write_json_atomic(path, {"a": 2})
    assert json.loads(path.read_text()) == {"a": 1} and [p.name for p in tmp_path.iterdir()] == ["result.json"]


def test_checkpoints_this_user_wrote_load_silently_others_warn_once(tmp_path, monkeypatch, capsys):
    from app import checkpoints

    monkeypatch.setenv("DROVER_STATE_DIR", str(tmp_path / "state"))
    monkeypatch.setattr(checkpoints, "_warned", set())
    mine = _ckpt(tmp_path, 1)
    checkpoints.record_written(mine)
    assert checkpoints.warn_if_untrusted(mine) and capsys.readouterr().err == ""
    (mine / "state").write_text("changed")  # e.g. a pickle swapped in
    assert not checkpoints.warn_if_untrusted(mine)
    assert not checkpoints.warn_if_untrusted(mine)  # once per checkpoint
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "was not written by drover for this user, or was changed since" in err
    theirs = _ckpt(tmp_path, 2)
    (theirs / "state").write_text("someone else's")
    assert not checkpoints.warn_if_untrusted(theirs) and "iter_000002" in capsys.readouterr().err

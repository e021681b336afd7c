"""progress.csv: a resumed run appends under the right columns, also after a version changed them."""

from __future__ import annotations

import csv
import io
from dataclasses import fields
from pathlib import Path

from app.metrics import IterationMetrics
from app.progress import ProgressWriter


def _metrics(iteration: int) -> IterationMetrics:
    values = {f.name: 0.0 for f in fields(IterationMetrics)}
    values.update(iteration=iteration, env_steps=100 * iteration, kl_coeff=0.5, episode_return_mean=7.0)
    return IterationMetrics(**values)


def _write(output: Path, iteration: int) -> None:
    writer = ProgressWriter(output, total=None, stream=io.StringIO())
    writer.write(_metrics(iteration), eta_s=0.0)
    writer.close()


def _rows(output: Path) -> list[dict[str, str]]:
    with open(output / "progress.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_resume_appends_under_the_same_header(tmp_path: Path) -> None:
    _write(tmp_path, 1)
    _write(tmp_path, 2)
    rows = _rows(tmp_path)
    assert [r["iteration"] for r in rows] == ["1", "2"]
    assert (tmp_path / "progress.csv").read_text().count("iteration") == 1


def test_resume_into_an_older_header_realigns_its_rows(tmp_path: Path) -> None:
    """An older version's file lacks ``kl_coeff`` and has a column this version dropped."""
    old_fields = ["iteration", "env_steps", "episode_return_mean", "retired_column"]
    with open(tmp_path / "progress.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=old_fields)
        writer.writeheader()
        writer.writerow({"iteration": 1, "env_steps": 100, "episode_return_mean": 3.0, "retired_column": 9})
    _write(tmp_path, 2)
    rows = _rows(tmp_path)
    assert [r["iteration"] for r in rows] == ["1", "2"]
    assert [r["env_steps"] for r in rows] == ["100", "200"]
    assert [r["kl_coeff"] for r in rows] == ["", "0.5"]
    assert [r["retired_column"] for r in rows] == ["9", ""]
    assert list(rows[0])[: len(fields(IterationMetrics))] == [f.name for f in fields(IterationMetrics)]

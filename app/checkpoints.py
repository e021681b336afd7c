"""Checkpoint retention and atomic result files.

``drover train`` saves a checkpoint every ``--checkpoint-every`` iterations; ``CheckpointKeeper`` keeps the
newest ``keep`` of them and the one with the best return so far (a run's ``final`` checkpoint is never
pruned, nor the checkpoint the run was resumed from), so a long run's disk use stays bounded.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any


def write_json_atomic(path: Path, data: Any) -> None:
    """Write ``path`` through a temporary file in its directory and ``os.replace``: a reader (or a
    crash mid-write) sees the old file or the new one, never half of one."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=2, default=str)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class CheckpointKeeper:
    """The newest ``keep`` periodic checkpoints plus the best-return one; the others are deleted."""

    def __init__(self, keep: int, protected: Path | None = None) -> None:
        if keep < 1:
            raise ValueError(f"keep = {keep}; allowed values: an int >= 1")
        self.keep = keep
        self.protected = protected.resolve() if protected is not None else None
        self.saved: list[tuple[Path, float]] = []  # (path, return at save), oldest first

    def best(self) -> Path | None:
        scored = [(r, i, p) for i, (p, r) in enumerate(self.saved) if not math.isnan(r)]
        return max(scored)[2] if scored else None

    def add(self, path: Path, episode_return: float) -> list[Path]:
        """Record a new periodic checkpoint; returns the checkpoints deleted."""
        self.saved.append((Path(path), episode_return))
        best = self.best()
        newest = {p for p, _ in self.saved[-self.keep :]}
        deleted = []
        for p, r in list(self.saved):
            if p in newest or p == best or (self.protected is not None and p.resolve() == self.protected):
                continue
            shutil.rmtree(p, ignore_errors=True)
            self.saved.remove((p, r))
            deleted.append(p)
        return deleted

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


# --- which checkpoints this user wrote --------------------------------------------------------------
#
# An RLlib checkpoint holds pickles: loading one runs whatever code they name. Every checkpoint Drover
# writes gets its content digest recorded in a per-user file; loading a checkpoint whose digest is not
# there (written by someone else, elsewhere, or changed since) warns once. It is a warning, not a lock:
# the README says what is safe to load.

TRUST_FILE = "trusted_checkpoints.json"
_warned: set[str] = set()


def _state_dir() -> Path:
    base = os.environ.get("DROVER_STATE_DIR") or os.environ.get("XDG_STATE_HOME")
    return Path(base) / "drover" if base else Path.home() / ".local" / "state" / "drover"


def checkpoint_digest(path: Path) -> str:
    """sha256 over every file of the checkpoint directory (relative path and content), in path order."""
    import hashlib

    h = hashlib.sha256()
    for f in sorted(p for p in Path(path).rglob("*") if p.is_file()):
        h.update(str(f.relative_to(path)).encode() + b"\0")
        with f.open("rb") as stream:
            for block in iter(lambda: stream.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def _trusted() -> dict[str, str]:
    try:
        return dict(json.loads((_state_dir() / TRUST_FILE).read_text()))
    except (OSError, ValueError, TypeError):
        return {}


def record_written(path: Path) -> None:
    """Note that this user wrote the checkpoint at ``path`` (its digest → its path)."""
    state = _state_dir()
    try:
        state.mkdir(parents=True, exist_ok=True)
        trusted = _trusted()
        trusted[checkpoint_digest(path)] = str(Path(path).resolve())
        write_json_atomic(state / TRUST_FILE, dict(list(trusted.items())[-10_000:]))
    except OSError:
        pass  # no state dir (read-only home): the checkpoint will warn when loaded


def warn_if_untrusted(path: Path, stream: Any = None) -> bool:
    """One line on stderr (once per checkpoint and process) unless this user wrote ``path`` as it is now;
    returns whether it was written by this user."""
    import sys

    if checkpoint_digest(path) in _trusted():
        return True
    key = str(Path(path).resolve())
    if key not in _warned:
        _warned.add(key)
        print(
            f"drover: warning: {path} was not written by drover for this user, or was changed since; loading it "
            "runs the code its pickles name: load only checkpoints you trust",
            file=stream or sys.stderr,
        )
    return False

"""Finished chunks of a sweep on disk, written atomically as they finish, so an interrupted run
keeps its work and ``--resume`` computes only what is missing."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pandas as pd

from ..systems.schema import InvalidInput


class ChunkStore:
    """Finished chunks as parquet files under ``DIR/chunks``, written atomically as they finish.

    A manifest ties them to one sweep (its hash, case count and chunk size), so a resumed run can
    only reuse chunks of the same sweep.
    """

    def __init__(self, out: Path, key: str, n_cases: int, chunk: int):
        self.dir = Path(out) / "chunks"
        self.manifest = {"key": key, "n_cases": n_cases, "chunk": chunk}

    def _path(self, i: int) -> Path:
        return self.dir / f"part-{i:06d}.parquet"

    def existing(self) -> dict | None:
        path = self.dir / "manifest.json"
        return json.loads(path.read_text()) if path.exists() else None

    def open(self, resume: bool) -> set[int]:
        """Prepare the store; returns the indices of chunks already done (only when resuming)."""
        old = self.existing()
        done = sorted(self.dir.glob("part-*.parquet")) if old else []
        if old and not resume and done:
            raise InvalidInput(
                f"{self.dir} holds {len(done)} finished chunk(s) of an unfinished run; pass --resume "
                f"to finish it or --overwrite to discard it"
            )
        if resume and old and old != self.manifest:
            raise InvalidInput(
                f"{self.dir} belongs to another sweep or chunk size ({old}); --resume needs the same "
                f"spec and --chunk (now {self.manifest}); use --overwrite to discard it"
            )
        if not resume or not old:
            shutil.rmtree(self.dir, ignore_errors=True)
            self.dir.mkdir(parents=True)
            (self.dir / "manifest.json").write_text(json.dumps(self.manifest))
            return set()
        return {int(p.stem.split("-")[1]) for p in done}

    def write(self, i: int, df: pd.DataFrame) -> None:
        tmp = self._path(i).with_suffix(".tmp")
        df.to_parquet(tmp, index=False)
        os.replace(tmp, self._path(i))

    def read(self, i: int) -> pd.DataFrame:
        return pd.read_parquet(self._path(i))

    def clear(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)

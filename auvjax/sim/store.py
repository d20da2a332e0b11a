"""Outputs on disk: one writer per output folder, and the finished chunks of a sweep, written
atomically as they finish, so an interrupted run keeps its work and a resumed one computes only
what is missing.

A refusal names the parameters that proceed as ``{resume}``, ``{overwrite}``, ``{out}``, ``{chunk}``
(:class:`~auvjax.systems.schema.InvalidInput`): the command line writes them as its flags."""

from __future__ import annotations

import json
import os
import shutil
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..systems.schema import InvalidInput

#: How the library writes the switches a refusal names (the command line: its flags).
SWITCHES = {"resume": "resume=True", "overwrite": "overwrite=True"}


def output_folder(path: str | Path) -> Path:
    """Create ``path`` if needed and check that files can be written in it.

    Raises:
        InvalidInput: it cannot be created (a file is in the way, no permission) or written.
    """
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        raise InvalidInput(f"cannot write in the output folder {out}: {exc.strerror or exc}") from None
    return out


class FolderLock:
    """One writer per output folder: an OS file lock (``filelock``) held while a command writes.

    A second writer is refused with one line naming the holder (its PID, host, command and start,
    from ``.auvjax.writer``). The operating system releases the lock when its holder dies, so a
    lock left by a killed run never blocks a resume.
    """

    def __init__(self, folder: str | Path, command: str | None = None):
        self.folder = Path(folder)
        self.command = command or " ".join(["auvjax", *sys.argv[1:]])
        self._lock = None

    @property
    def holder_file(self) -> Path:
        return self.folder / ".auvjax.writer"

    def __enter__(self) -> FolderLock:
        from filelock import FileLock, Timeout

        self._lock = FileLock(self.folder / ".auvjax.lock", timeout=0)
        try:
            self._lock.acquire()
        except Timeout:
            raise InvalidInput(
                f"{self.folder} is being written by another auvjax run ({self._holder()}); wait for it "
                "to finish or write elsewhere ({out})",
                names=("out",),
                spelled=SWITCHES,
            ) from None
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "command": self.command,
            "since": time.time(),
        }
        self.holder_file.write_text(json.dumps(info))
        return self

    def _holder(self) -> str:
        try:
            h = json.loads(self.holder_file.read_text())
            since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(h["since"]))
            return f"pid {h['pid']} on {h['host']}, `{h['command']}`, since {since}"
        except (OSError, ValueError, KeyError, TypeError):
            return "holder unknown"

    def __exit__(self, *exc) -> None:
        self.holder_file.unlink(missing_ok=True)
        self._lock.release()


class ChunkStore:
    """Finished chunks as parquet files under ``DIR/chunks`` (or ``DIR/<name>``), written
    atomically as they finish: a partitioned Parquet dataset, one file per chunk.

    A manifest ties them to one sweep (its hash, case count and chunk size), so a resumed run can
    only reuse chunks of the same sweep.
    """

    def __init__(
        self, out: Path, key: str, n_cases: int, chunk: int, name: str = "chunks", *, kept: bool = True
    ):
        """``kept=False``: the chunks are joined into one file once all are done, then deleted;
        they are written uncompressed and without column statistics (:func:`write_table`)."""
        self.dir = Path(out) / name
        self.manifest = {"key": key, "n_cases": n_cases, "chunk": chunk}
        self.kept = kept

    def _path(self, i: int) -> Path:
        return self.dir / f"part-{i:06d}.parquet"

    def existing(self) -> dict | None:
        """The manifest of the chunks in this store's folder, None when there is none.

        Raises:
            InvalidInput: it cannot be read, or is not a manifest (damaged: the chunks beside it
                are not trusted).
        """
        path = self.dir / "_manifest.json"
        if not path.exists():
            return None
        try:
            old = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            old = exc
        fields = {"key": str, "n_cases": int, "chunk": int}
        if not isinstance(old, dict) or not all(isinstance(old.get(k), t) for k, t in fields.items()):
            raise InvalidInput(
                f"{path} is damaged, so the chunks beside it cannot be trusted; pass {{overwrite}} to "
                "discard them (or write elsewhere, {out})",
                names=("overwrite", "out"),
                spelled=SWITCHES,
            )
        return old

    def check(self, resume: bool) -> None:
        """Refuse what :meth:`open` would discard or cannot reuse: an earlier run's chunks without
        ``resume``, another sweep's with it.

        Raises:
            InvalidInput: naming the earlier run and the flag that proceeds.
        """
        old = self.existing()
        if not old:
            return
        if old.pop("finished", False) and not resume:
            raise InvalidInput(
                finished_refusal(self.dir, old["n_cases"]),
                names=("resume", "overwrite", "out"),
                spelled=SWITCHES,
            )
        done = list(self.dir.glob("part-*.parquet"))
        if not resume and done:
            raise InvalidInput(
                f"{self.dir} holds {len(done)} finished chunk(s) of an unfinished run; pass {{resume}} "
                "to finish it or {overwrite} to discard it",
                names=("resume", "overwrite"),
                spelled=SWITCHES,
            )
        if resume and old != self.manifest:
            raise InvalidInput(
                self._other(old), "resume", names=("chunk", "overwrite", "out"), spelled=SWITCHES
            )

    def _other(self, old: dict) -> str:
        """Why an earlier run's chunks cannot be resumed by this one."""
        now = self.manifest
        if (old.get("key"), old.get("n_cases")) == (now["key"], now["n_cases"]):
            return (
                f"{self.dir} holds this sweep's chunks of {old.get('chunk')} cases (now {now['chunk']}); "
                f"resume with {{chunk}} {old.get('chunk')} (on as many devices), or {{overwrite}} to discard "
                "them"
            )
        return (
            f"{self.dir} holds chunks of another sweep (spec key {old.get('key')}, {old.get('n_cases')} "
            f"cases; now {now['key']}, {now['n_cases']}); {{resume}} needs the same spec: use {{overwrite}} "
            "to discard them, or write elsewhere ({out})"
        )

    def open(self, resume: bool) -> set[int]:
        """Prepare the store (after :meth:`check`); returns the indices of chunks already done
        (only when resuming)."""
        self.check(resume)
        old = self.existing()
        done = sorted(self.dir.glob("part-*.parquet")) if old else []
        if not resume or not old:
            shutil.rmtree(self.dir, ignore_errors=True)
            self.dir.mkdir(parents=True)
            write_atomically(self.dir / "_manifest.json", json.dumps(self.manifest))
            return set()
        return {int(p.stem.split("-")[1]) for p in done}

    def finish(self) -> None:
        """Mark the store as a finished run's results (kept as a dataset, not discarded)."""
        write_atomically(self.dir / "_manifest.json", json.dumps({**self.manifest, "finished": True}))

    def write(self, i: int, df: pd.DataFrame) -> None:
        tmp = self.dir / f".{self._path(i).name}.tmp"  # hidden: dataset readers skip it
        write_table(df, tmp, kept=self.kept)
        os.replace(tmp, self._path(i))

    def read(self, i: int) -> pd.DataFrame:
        return pd.read_parquet(self._path(i))

    def read_checked(self, i: int, cases) -> tuple[pd.DataFrame | None, str | None]:
        """A finished chunk if it reads back whole, with exactly the rows of its planned cases;
        else ``(None, why)``: a truncated or corrupted file is recomputed, never trusted."""
        try:
            df = self.read(i)
        except Exception as exc:  # pyarrow raises several kinds for a damaged file
            return None, f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        if "case" not in df or len(df) != len(cases) or not (df["case"].to_numpy() == cases).all():
            return None, f"it holds {len(df)} rows, not the {len(cases)} cases planned for it"
        return df, None

    def clear(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)


def write_atomically(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a hidden temporary file beside it: a reader, or a run
    killed while writing, sees the old file whole or the new one, never part of one."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def finished_refusal(where: Path, n_cases: int) -> str:
    """Why a run into a finished sweep's folder is refused without resuming or overwriting."""
    return (
        f"{where} holds the results of a finished sweep ({n_cases:,} cases); pass {{resume}} to keep them "
        "(same spec; the figures are drawn again), {overwrite} to recompute them, or write elsewhere ({out})"
    )


def write_table(df: pd.DataFrame, path: str | Path, *, kept: bool = True) -> None:
    """A results table as parquet (see :func:`_write_arrow`)."""
    import pyarrow as pa

    _write_arrow(pa.Table.from_pandas(df, preserve_index=False), path, kept=kept)


def _write_arrow(table, path: str | Path, *, kept: bool = True) -> None:
    """An Arrow table as parquet, dictionary-encoding only its text columns (``status``,
    ``controller``): pyarrow's default tries a dictionary on every column, and metrics and drawn
    inputs rarely repeat, so it took twice as long and wrote larger files (1.67 against 1.33 MB for
    16,384 rows).

    ``kept=False``: a file read once and deleted (a chunk of a table that is joined into one file)
    is written without compression or column statistics. A sweep's chunks are written while the
    next one computes, on the same cores (the docs' performance page has the figures)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    strings = (pa.types.is_string, pa.types.is_large_string)
    text = [f.name for f in table.schema if any(is_(f.type) for is_ in strings)]
    once = {} if kept else {"compression": "none", "write_statistics": False}
    pq.write_table(table, path, use_dictionary=text, **once)


class Results:
    """A results table on disk, read out of core: one parquet file, or a partitioned dataset (the
    ``part-*.parquet`` files of a :class:`ChunkStore`). Rows are in no particular order (a
    dataset's are in chunk order); :meth:`read` and :meth:`rows` sort them by ``case``."""

    def __init__(self, files: list[Path]):
        self.files = [str(f) for f in files]

    @classmethod
    def in_folder(cls, out: str | Path) -> Results:
        """A sweep folder's ``results.parquet``, else its ``results/`` dataset."""
        out = Path(out)
        if (out / "results.parquet").exists():
            return cls([out / "results.parquet"])
        parts = sorted((out / "results").glob("part-*.parquet"))
        if not parts:
            raise InvalidInput(f"{out} holds no results (results.parquet or results/part-*.parquet)")
        return cls(parts)

    def _dataset(self):
        import pyarrow.dataset as ds

        return ds.dataset(self.files, format="parquet")

    @property
    def n_rows(self) -> int:
        return self._dataset().count_rows()

    @property
    def columns(self) -> list[str]:
        return self._dataset().schema.names

    def batches(self, columns: list[str] | None = None, rows: int = 1 << 18):
        """The table as DataFrames of at most ``rows`` rows (the ``columns`` asked for only).

        Files are read one after the other, synchronously: a dataset scanner reads ahead of a
        slow consumer without a tight bound (measured: 1 GB held on a 10 M-row table)."""
        import pyarrow.parquet as pq

        for f in self.files:
            for b in pq.ParquetFile(f).iter_batches(batch_size=rows, columns=columns):
                if b.num_rows:
                    yield b.to_pandas()

    def write_joined(self, path: str | Path) -> None:
        """The table as one parquet file in case order, written from Arrow (no pandas copy of it:
        a sweep joins its parts while its figures are drawn, and the two shared the memory)."""
        table = self._dataset().to_table()
        _write_arrow(table.sort_by("case") if "case" in table.column_names else table, path)

    def read(self, columns: list[str] | None = None) -> pd.DataFrame:
        """The whole table in memory, in case order (for small tables)."""
        df = self._dataset().to_table(columns=columns).to_pandas()
        return df.sort_values("case", kind="stable").reset_index(drop=True) if "case" in df else df

    def rows(self, cases, columns: list[str] | None = None) -> pd.DataFrame:
        """The rows of the given case indices, in the order given."""
        import pyarrow.dataset as ds

        cases = np.asarray(cases, np.int64)
        if columns is not None and "case" not in columns:
            columns = ["case", *columns]
        table = self._dataset().to_table(columns=columns, filter=ds.field("case").isin(cases))
        df = table.to_pandas().set_index("case", drop=False)
        return df.loc[cases].reset_index(drop=True)

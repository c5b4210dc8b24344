"""Run logging: ``progress.csv`` rows, TensorBoard scalars and per-episode statistics."""

from __future__ import annotations

import csv
import math
import os
from collections import deque
from pathlib import Path
from typing import Any

import torch


class EpisodeStats:
    """Accumulates the per-episode values of ``info["episode"]`` masked by ``info["_episode"]``.

    Generic over the env's keys: ``return``, ``length`` and whatever metrics the task reports
    (success, collision, ...). :meth:`pop_means` returns the mean of each key over the episodes
    finished since the previous call, as ``episode_<key>``; non-finite values (a task's NaN for
    "undefined", such as the time to target of a missed episode) are left out of the mean.
    """

    def __init__(self, window: int = 100) -> None:
        self.sums: dict[str, float] = {}
        self.counts: dict[str, int] = {}
        self.total_episodes = 0
        self.recent: dict[str, deque[float]] = {}
        self.window = window

    def update(self, info: dict[str, Any]) -> None:
        if "_episode" not in info:
            return
        mask = info["_episode"]
        n = int(mask.sum())
        if n == 0:
            return
        self.total_episodes += n
        for key, value in info["episode"].items():
            done = value[mask].to(torch.float64)
            done = done[torch.isfinite(done)]  # NaN marks "undefined" (e.g. time of a miss)
            self.sums[key] = self.sums.get(key, 0.0) + float(done.sum())
            self.counts[key] = self.counts.get(key, 0) + done.numel()
            self.recent.setdefault(key, deque(maxlen=self.window)).extend(done.tolist())

    def pop_means(self) -> dict[str, float]:
        means = {
            f"episode_{k}": self.sums[k] / self.counts[k] if self.counts[k] else math.nan
            for k in self.sums
        }
        self.sums.clear()
        self.counts.clear()
        return means

    def recent_mean(self, key: str) -> float:
        values = self.recent.get(key)
        return sum(values) / len(values) if values else math.nan


class RunLogger:
    """Appends rows to ``out_dir/progress.csv`` and mirrors them to TensorBoard.

    ``out_dir=None`` keeps the rows in memory only (``rows``). TensorBoard logging goes to
    ``out_dir/tensorboard`` when ``torch.utils.tensorboard`` can be imported, else it is skipped
    silently. A row may add keys later rows did not have (episode metrics appear once the first
    episodes end): the CSV is then rewritten with the wider header.

    ``keep_until`` (a resumed run's start step): the rows of an existing ``progress.csv`` with
    ``step <= keep_until`` are kept above the new ones (the file is history across resumes);
    rows past it, logged after the checkpoint by a run that was killed, are dropped. With
    ``keep_until=0`` (a fresh run) an existing file is replaced at the first row.
    :attr:`rows` holds only this run's rows; :attr:`kept_rows` the earlier ones (as read).
    """

    def __init__(
        self, out_dir: str | Path | None, tensorboard: bool = True, keep_until: int = 0
    ) -> None:
        self.rows: list[dict[str, float]] = []
        self.kept_rows: list[dict[str, str]] = []
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.csv_path = self.out_dir / "progress.csv" if self.out_dir is not None else None
        self.fieldnames: list[str] = []
        self.writer = None
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            if keep_until > 0 and self.csv_path.is_file():
                self._keep_rows(keep_until)
            if tensorboard:
                try:
                    from torch.utils.tensorboard import SummaryWriter
                except ImportError:
                    pass
                else:
                    self.writer = SummaryWriter(str(self.out_dir / "tensorboard"))

    def _keep_rows(self, keep_until: int) -> None:
        with open(self.csv_path, newline="", encoding="utf-8", errors="replace") as handle:
            reader = csv.DictReader(handle)
            self.fieldnames = list(reader.fieldnames or [])
            for row in reader:
                try:
                    step = float(row.get("step") or "nan")
                except ValueError:
                    continue  # a torn last line of a killed run
                if step <= keep_until:
                    self.kept_rows.append({k: v for k, v in row.items() if k is not None})
        self._write([], mode="w")

    def log(self, row: dict[str, float]) -> None:
        self.rows.append(dict(row))
        if self.csv_path is not None:
            new_keys = [k for k in row if k not in self.fieldnames]
            if new_keys or not self.csv_path.exists():
                self.fieldnames += new_keys
                self._write(self.rows, mode="w")
            else:
                self._write([row], mode="a")
        if self.writer is not None:
            step = int(row.get("step", len(self.rows)))
            for key, value in row.items():
                if key != "step" and isinstance(value, int | float) and math.isfinite(value):
                    self.writer.add_scalar(key, value, step)
            self.writer.flush()

    def _write(self, rows: list[dict[str, float]], mode: str) -> None:
        """Append ``rows``; ``mode="w"`` rewrites the file (header, kept rows, ``rows``) into a
        temporary sibling renamed over it, so a kill mid-rewrite loses no history."""
        target = self.csv_path if mode == "a" else self.csv_path.with_name(".progress.csv.tmp")
        with open(target, mode, newline="", encoding="utf-8") as handle:
            writer = csv.DictWriter(
                handle, fieldnames=self.fieldnames, restval="", extrasaction="ignore"
            )
            if mode == "w":
                writer.writeheader()
                writer.writerows(self.kept_rows)
            writer.writerows(rows)
        if mode == "w":
            os.replace(target, self.csv_path)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None

"""The sweep's SQLite store: one row per trial and per bound, committed as each ends."""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path

from planner.experiments.sweep.spec import (
    DB_NAME,
    TRIALS_DIR,
    SweepError,
    SweepSpec,
    Trial,
    _BoundJob,
    _canonical,
    _resolved,
)

_SCHEMA = """
CREATE TABLE IF NOT EXISTS sweep (spec_hash TEXT NOT NULL, name TEXT NOT NULL, spec TEXT NOT NULL,
    trials INTEGER NOT NULL, created REAL NOT NULL);
CREATE TABLE IF NOT EXISTS bounds (scenario_hash TEXT PRIMARY KEY, scenario TEXT NOT NULL,
    bound REAL, bound_optimal INTEGER, bound_method TEXT, solver_sum_aoi TEXT, seconds REAL,
    attempts INTEGER NOT NULL, status TEXT NOT NULL, error TEXT, worker_pid INTEGER,
    started REAL, finished REAL);
CREATE TABLE IF NOT EXISTS trials (key TEXT PRIMARY KEY, position INTEGER NOT NULL,
    spec_hash TEXT NOT NULL, scenario TEXT NOT NULL, scenario_hash TEXT NOT NULL,
    seed INTEGER NOT NULL, preset TEXT, hyperparameters TEXT NOT NULL, steps INTEGER,
    sum_aoi TEXT, bound REAL, bound_optimal INTEGER, bound_method TEXT, env_steps INTEGER,
    gradient_steps INTEGER, train_seconds REAL, seconds_to_bound REAL, eval_seconds REAL,
    seconds REAL, checkpoint TEXT, metrics TEXT, attempts INTEGER NOT NULL, status TEXT NOT NULL,
    error TEXT, worker_pid INTEGER, started REAL, finished REAL);
"""


def _db_path(out_dir: str | Path) -> Path:
    return Path(out_dir) / DB_NAME


def _connect_existing(out_dir: str | Path) -> sqlite3.Connection:
    path = _db_path(out_dir)
    if not path.exists():
        raise SweepError(f"{out_dir}: no {DB_NAME} there (not the folder of a sweep)")
    connection = sqlite3.connect(path, timeout=30)
    connection.row_factory = sqlite3.Row
    return connection


class _Store:
    """DIR/sweep.db and DIR/trials/KEY/: rows committed one by one, as each job ends."""

    def __init__(self, out: Path, spec: SweepSpec, digest: str, total: int, resume: bool):
        self.out = out
        self.digest = digest
        path = _db_path(out)
        if path.exists() and not resume:
            raise SweepError(f"{out} already holds a sweep ({DB_NAME}): use --resume or another --out")
        out.mkdir(parents=True, exist_ok=True)
        self.connection = sqlite3.connect(path, timeout=30)
        self.connection.row_factory = sqlite3.Row
        self.connection.executescript(_SCHEMA)
        row = self.connection.execute("SELECT spec_hash FROM sweep").fetchone()
        if row is None:
            self.connection.execute(
                "INSERT INTO sweep VALUES (?, ?, ?, ?, ?)",
                (digest, spec.name, _canonical(_resolved(spec)), total, time.time()),
            )
            self.connection.commit()
        elif row["spec_hash"] != digest:
            self.connection.close()
            raise SweepError(
                f"{path} holds the sweep of spec {row['spec_hash']}, not of this "
                f"spec {digest}: resume it with its own spec, or use another --out"
            )

    def close(self) -> None:
        self.connection.close()

    def done_keys(self) -> set[str]:
        rows = self.connection.execute("SELECT key FROM trials WHERE status = 'done'")
        return {row["key"] for row in rows}

    def done_bounds(self) -> dict[str, dict]:
        rows = self.connection.execute("SELECT * FROM bounds WHERE status = 'done'")
        return {
            row["scenario_hash"]: {**dict(row), "solver_sum_aoi": json.loads(row["solver_sum_aoi"])}
            for row in rows
        }

    def trial_dir(self, key: str) -> Path:
        return self.out / TRIALS_DIR / key

    def store_bound(self, job: _BoundJob, result: dict, attempts: int) -> None:
        solver = result.get("solver_sum_aoi")
        self.connection.execute(
            "INSERT OR REPLACE INTO bounds VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                job.scenario_hash,
                job.scenario,
                result.get("bound"),
                result.get("bound_optimal"),
                result.get("bound_method"),
                None if solver is None else json.dumps(solver),
                result.get("seconds"),
                attempts,
                result["status"],
                result.get("error"),
                result.get("worker_pid"),
                result.get("started"),
                result.get("finished"),
            ),
        )
        self.connection.commit()

    def store_trial(self, trial: Trial, position: int, result: dict, attempts: int) -> None:
        folder = self.trial_dir(trial.key)
        files = result.get("files", {})
        if files:
            folder.mkdir(parents=True, exist_ok=True)
        for name, body in files.items():
            (folder / name).write_bytes(body)
        (folder / "worker.pid").unlink(missing_ok=True)  # the worker is gone: a stale pid misleads
        relative = {
            name: f"{TRIALS_DIR}/{trial.key}/{name}" if name in files else None
            for name in ("dqn.pt", "metrics.csv")
        }
        bound_sum_aoi, bound_optimal, bound_method = trial.bound or (None, None, None)
        sum_aoi = result.get("sum_aoi")
        self.connection.execute(
            "INSERT OR REPLACE INTO trials VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, "
            "?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                trial.key,
                position,
                self.digest,
                trial.scenario,
                trial.scenario_hash,
                trial.seed,
                trial.preset,
                json.dumps(trial.hyperparameters),
                trial.steps,
                None if sum_aoi is None else json.dumps(sum_aoi),
                bound_sum_aoi,
                bound_optimal,
                bound_method,
                result.get("env_steps"),
                result.get("gradient_steps"),
                result.get("train_seconds"),
                result.get("seconds_to_bound"),
                result.get("eval_seconds"),
                result.get("seconds"),
                relative["dqn.pt"],
                relative["metrics.csv"],
                attempts,
                result["status"],
                result.get("error"),
                result.get("worker_pid"),
                result.get("started"),
                result.get("finished"),
            ),
        )
        self.connection.commit()

    def count_done(self) -> int:
        return self.connection.execute("SELECT COUNT(*) FROM trials WHERE status = 'done'").fetchone()[0]


def read_results(out_dir) -> list[dict]:
    """One dict per stored trial (done or failed), in the spec's trial order."""
    out = Path(out_dir).resolve()
    connection = _connect_existing(out)
    try:
        rows = connection.execute("SELECT * FROM trials ORDER BY position").fetchall()
    finally:
        connection.close()
    results = []
    for row in rows:
        record = dict(row)
        record["hyperparameters"] = json.loads(record["hyperparameters"])
        record["sum_aoi"] = json.loads(record["sum_aoi"]) if record["sum_aoi"] else {}
        record["bound_optimal"] = None if record["bound_optimal"] is None else bool(record["bound_optimal"])
        for name in ("checkpoint", "metrics"):
            if record[name] is not None:
                record[name] = str(out / record[name])
        results.append(record)
    return results


def read_bounds(out_dir) -> list[dict]:
    """One dict per stored bound job: scenario, bound, bound_optimal, bound_method,
    solver_sum_aoi, seconds, attempts, status, error, worker_pid, started, finished."""
    connection = _connect_existing(out_dir)
    try:
        rows = connection.execute("SELECT * FROM bounds").fetchall()
    finally:
        connection.close()
    return [{**dict(row), "solver_sum_aoi": json.loads(row["solver_sum_aoi"] or "{}")} for row in rows]


def _sweep_row(out_dir) -> dict:
    connection = _connect_existing(out_dir)
    try:
        return dict(connection.execute("SELECT * FROM sweep").fetchone())
    finally:
        connection.close()

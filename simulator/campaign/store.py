"""The campaign database (SQLite): one row per simulation, event tables, written atomically.

Each finished simulation is inserted in a single transaction (its row and all its events), so a
campaign killed at any moment holds only whole simulations; ``--resume`` skips the ids already
present. The campaign's configuration key is stored once; a database of another configuration is
refused unless mixing is explicitly allowed.

Durability: the database is in WAL mode with ``synchronous=FULL`` (a commit is on disk before
the next simulation is saved; a SIGKILL, even in the middle of a commit, leaves the last
committed state, and readers such as ``skylane report`` never block the writer). While a
campaign runs, or after it was killed, committed results may still sit in ``DB-wal``: keep that
file with the database (opening the database, e.g. by ``--resume``, folds it back in). One
coordinator at a time writes a database: :class:`CampaignLock` (``DB.lock``) refuses a second.
"""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path
from typing import ClassVar

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: no cross-process lock
    fcntl = None

import numpy as np

from companion.errors import FieldError, UserError
from simulator.campaign.runner import SimRecord
from simulator.campaign.spec import CampaignConfig

#: Bumped whenever a table changes; a database of another version is refused, not misread.
SCHEMA_VERSION = 2

SCHEMA = """
CREATE TABLE IF NOT EXISTS campaign (key TEXT PRIMARY KEY, config TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS simulations (
    sim_id TEXT PRIMARY KEY, campaign TEXT NOT NULL, band_lo REAL, band_hi REAL,
    band INTEGER, sim_index INTEGER, mode TEXT,
    attempts INTEGER, replans INTEGER, failures INTEGER, discarded INTEGER, uavs_flown INTEGER,
    activations INTEGER, resolution_failures INTEGER, decoupled_failures INTEGER,
    losses_of_separation INTEGER, terrain_collisions INTEGER, arrived INTEGER,
    sim_s REAL, wall_s REAL, unreachable INTEGER, timed_out INTEGER,
    timeout_candidates INTEGER, attempts_replanned INTEGER, limited_failures INTEGER,
    conflict_discards INTEGER, vehicle_resolutions INTEGER, vehicle_failures INTEGER,
    unreported INTEGER);
CREATE TABLE IF NOT EXISTS uavs (
    sim_id TEXT, slot INTEGER, draws INTEGER, attempts INTEGER, replans INTEGER,
    failures INTEGER, discarded INTEGER, altitude_m REAL, speed_mps REAL, radius_m REAL,
    route_m REAL, unreachable INTEGER, timed_out INTEGER, replanned INTEGER,
    limited INTEGER, conflict_discards INTEGER, PRIMARY KEY (sim_id, slot));
CREATE TABLE IF NOT EXISTS los_events (sim_id TEXT, t REAL, uav_a INTEGER, uav_b INTEGER,
    distance_m REAL);
CREATE TABLE IF NOT EXISTS terrain_events (sim_id TEXT, t REAL, uav INTEGER, x REAL, y REAL,
    z REAL);
CREATE TABLE IF NOT EXISTS snapshots (sim_id TEXT PRIMARY KEY, shape TEXT, positions BLOB);
"""

SIM_COLUMNS = ("attempts", "replans", "failures", "discarded", "uavs_flown", "activations",
               "resolution_failures", "decoupled_failures", "losses_of_separation",
               "terrain_collisions", "arrived", "sim_s", "wall_s", "unreachable", "timed_out",
               "timeout_candidates", "attempts_replanned", "limited_failures",
               "conflict_discards", "vehicle_resolutions", "vehicle_failures", "unreported")


def check_schema(con: sqlite3.Connection, path) -> None:
    """Refuse a campaign database written with another table layout (an older Skylane)."""
    tables = {n for (n,) in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    if "simulations" not in tables:
        raise UserError(f"{path}: not a Skylane campaign database (no simulations table)")
    version = con.execute("PRAGMA user_version").fetchone()[0]
    if version != SCHEMA_VERSION:
        raise UserError(f"{path}: a campaign database of schema {version}, this Skylane reads "
                        f"schema {SCHEMA_VERSION} (its counting changed); run the campaign "
                        "again into a new --db")
    # SQLite keeps any value in any column and SUM() reads text as 0: a figure summed over
    # an edited or damaged row would be silently wrong
    for column in ("band_lo", "band_hi", "band", "sim_index", *SIM_COLUMNS):
        row = con.execute(f"SELECT sim_id, typeof({column}) FROM simulations WHERE "
                          f"typeof({column}) NOT IN ('integer', 'real') LIMIT 1").fetchone()
        if row is not None:
            raise UserError(f"{path}: simulations.{column} of {row[0]!r} holds {row[1]}, not a "
                            "number; the database was edited or damaged")


def open_store(path: str | Path, config: CampaignConfig | list[CampaignConfig],
               allow_mixed: bool = False, check: bool = False) -> sqlite3.Connection:
    """Open (or create) a campaign database for ``config`` (WAL mode, synchronous commits);
    a list: the variants of one study (each stored under its key).

    ``check``: verify the file first (``PRAGMA quick_check``), as before resuming a campaign.

    Raises
    ------
    UserError
        The file is not a SQLite database, is another program's database or is damaged,
        or it belongs to another campaign configuration (none of its keys is one of
        ``config``'s, and ``allow_mixed`` is False).
    """
    configs = [config] if isinstance(config, CampaignConfig) else list(config)
    p = Path(path)
    if p.parent and not p.parent.exists():
        raise FieldError("db", f"directory {p.parent} does not exist")
    try:
        con = sqlite3.connect(p, timeout=30.0)
        tables = {n for (n,) in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        if tables and "campaign" not in tables:  # someone else's database: leave it untouched
            con.close()
            raise UserError(f"{p}: not a Skylane campaign database (it holds other tables: "
                            f"{', '.join(sorted(tables)[:3])})")
        con.execute("PRAGMA journal_mode=WAL")  # stays DELETE where WAL is unavailable
        con.execute("PRAGMA synchronous=FULL")
        if check:
            problems = [r for (r,) in con.execute("PRAGMA quick_check")]
            if problems != ["ok"]:
                con.close()
                raise UserError(f"{p}: the database is damaged ({problems[0]}); restore it from "
                                "a copy or start the campaign in another --db")
        if tables:
            try:
                check_schema(con, p)
            except UserError:
                con.close()
                raise
        con.executescript(SCHEMA)
        con.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        keys = [k for (k,) in con.execute("SELECT key FROM campaign")]
    except sqlite3.DatabaseError as exc:
        raise UserError(f"{p}: not a Skylane campaign database ({exc})") from None
    new = [c.key() for c in configs]
    if keys and not set(new) & set(keys) and not allow_mixed:
        con.close()
        raise UserError(f"{p}: holds another campaign configuration ({', '.join(keys)}; this "
                        f"one is {', '.join(new)}); use another --db or --allow-mixed")
    with con:
        con.executemany("INSERT OR IGNORE INTO campaign VALUES (?, ?)",
                        [(c.key(), c.as_json()) for c in configs])
    return con


class CampaignLock:
    """Exclusive right to write a campaign database, held by its coordinator while it runs.

    A POSIX record lock on ``DB.lock`` (holding the owner's pid): the kernel drops it when the
    owner dies, even by SIGKILL, and it is not inherited by worker processes, so a killed
    campaign can be resumed at once while a running one cannot be written by a second
    coordinator (which would run the same simulations again and collide on saving them).
    """

    _held: ClassVar[set[str]] = set()  # this process's locks (POSIX locks do not exclude the owner)

    def __init__(self, db: str | os.PathLike) -> None:
        self.db = Path(db)
        self.path = Path(f"{db}.lock")
        self._fd: int | None = None

    def __enter__(self) -> CampaignLock:
        if not self.path.parent.is_dir():
            raise FieldError("db", f"directory {self.path.parent} does not exist")
        key = str(self.path.resolve())
        if key in self._held:
            raise UserError(f"{self.db}: this process is already running a campaign on it")
        if fcntl is not None:
            self._fd = self._acquire()
        self._held.add(key)
        self._key = key
        return self

    def _acquire(self) -> int:
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                owner = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
                os.close(fd)
                raise UserError(f"{self.db}: another campaign (pid {owner}) is writing this "
                                "database; wait for it to finish or stop it, then --resume"
                                ) from None
            try:  # the previous owner may have removed the file between our open and lock
                if os.stat(self.path).st_ino == os.fstat(fd).st_ino:
                    break
            except FileNotFoundError:
                pass
            os.close(fd)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        return fd

    def __exit__(self, *exc) -> None:
        self._held.discard(self._key)
        if self._fd is not None:
            try:
                self.path.unlink()  # while still locked: a waiting opener then retries
            except FileNotFoundError:
                pass
            os.close(self._fd)
            self._fd = None


def finished(con: sqlite3.Connection) -> set[str]:
    """Ids of the simulations already stored."""
    return {s for (s,) in con.execute("SELECT sim_id FROM simulations")}


def save(con: sqlite3.Connection, config: CampaignConfig, rec: SimRecord) -> None:
    """Store one simulation and its events in one transaction (all or nothing)."""
    lo, hi = config.bands[rec.band]
    values = [getattr(rec, c) for c in SIM_COLUMNS]
    with con:
        con.execute(f"INSERT INTO simulations VALUES ({', '.join(['?'] * (7 + len(values)))})",
                    (rec.sim_id, config.key(), lo, hi, rec.band, rec.index, rec.mode, *values))
        con.executemany(f"INSERT INTO uavs VALUES ({', '.join(['?'] * 16)})",
                        [(rec.sim_id, *row) for row in rec.uav_rows])
        con.executemany("INSERT INTO los_events VALUES (?, ?, ?, ?, ?)",
                        [(rec.sim_id, *e) for e in rec.los])
        con.executemany("INSERT INTO terrain_events VALUES (?, ?, ?, ?, ?, ?)",
                        [(rec.sim_id, *e) for e in rec.terrain])
        if rec.snapshot is not None:
            con.execute("INSERT INTO snapshots VALUES (?, ?, ?)",
                        (rec.sim_id, ",".join(map(str, rec.snapshot.shape)),
                         rec.snapshot.tobytes()))


def _variants(con: sqlite3.Connection) -> dict[str, dict]:
    """{campaign key: its vehicle parameters}: "variant" (label, "" for the class's own),
    "phi_max_deg", "speed_mps" (lo, hi) and "turn_radius_m" (R = v^2 / (g tan phi_max) at
    the mean speed), from the stored configurations."""
    import json
    import math

    from companion.model import PHI_MAX, ModelParams
    from companion.vehicles import load_vehicle_classes

    out = {}
    for key, text in con.execute("SELECT key, config FROM campaign"):
        c = json.loads(text)
        lo, hi = c["speed_mps"]
        phi = c.get("phi_max_deg")
        label = "" if phi is None else CampaignConfig(
            phi_max_deg=phi, speed_mps=(lo, hi)).variant
        if phi is None:
            cls = load_vehicle_classes().get(c["vehicle_class"])
            phi = None if cls is None else math.degrees(
                ModelParams.from_classes([cls]).array[0][PHI_MAX])
        v = (lo + hi) / 2
        out[key] = {"variant": label, "phi_max_deg": phi, "speed_mps": [lo, hi],
                    "turn_radius_m": None if phi is None else
                    round(v * v / (9.80665 * math.tan(math.radians(phi))), 2)}
    return out


def band_metrics(con: sqlite3.Connection) -> list[dict]:
    """Per campaign (configuration key), band and mode: the paper's Tables 1-2 columns
    (eqs 11-13, the paper's counting), what the paper's counting leaves out, the ground
    truth, and the campaign's vehicle parameters (:func:`_variants`)."""
    sums = ", ".join(f"SUM({c})" for c in SIM_COLUMNS)
    rows = con.execute(f"SELECT campaign, band_lo, band_hi, mode, COUNT(*), {sums} FROM "
                       "simulations GROUP BY campaign, band_lo, band_hi, mode "
                       "ORDER BY band_lo, mode, campaign").fetchall()
    variants = _variants(con)
    unknown = {"variant": "", "phi_max_deg": None, "speed_mps": None, "turn_radius_m": None}
    out = []
    for key, lo, hi, mode, n, *values in rows:
        m = dict(zip(SIM_COLUMNS, values, strict=True))
        att, act = m["attempts"], m["activations"]

        def pct(k, of):
            return 100.0 * k / of if of else 0.0

        out.append({
            "band": f"{lo:g}-{hi:g}", "mode": mode, "campaign": key,
            **variants.get(key, unknown), "sims": n, "attempts": att,
            "replans": m["replans"], "failures": m["failures"],
            "replan_rate": pct(m["replans"], att), "failure_rate": pct(m["failures"], att),
            "attempts_replanned": m["attempts_replanned"],
            "attempts_replanned_share": pct(m["attempts_replanned"], att),
            "unreachable": m["unreachable"], "timed_out": m["timed_out"],
            "timeout_candidates": m["timeout_candidates"],
            "failures_at_the_limit": m["limited_failures"],
            "discarded_short": m["discarded"], "discarded_departure_conflict":
                m["conflict_discards"],
            "activations": act, "resolution_failures": m["resolution_failures"],
            "resolution_failure_rate": pct(m["resolution_failures"], act),
            "vehicle_resolutions": m["vehicle_resolutions"],
            "resolution_vehicle_failures": m["vehicle_failures"],
            "resolution_failure_rate_per_uav": pct(m["vehicle_failures"],
                                                   m["vehicle_resolutions"]),
            "decoupled_failures": m["decoupled_failures"],
            "decoupled_failure_rate": pct(m["decoupled_failures"], act),
            "losses_of_separation": m["losses_of_separation"],
            "terrain_collisions": m["terrain_collisions"],
            "truth_collisions_unreported": m["unreported"], "uavs_flown": m["uavs_flown"],
            "arrived": m["arrived"], "sim_s": m["sim_s"], "wall_s": m["wall_s"],
        })
    # a study's variants in order of turn radius within each band and mode
    out.sort(key=lambda m: (float(m["band"].split("-")[0]), m["mode"],
                            m["turn_radius_m"] or 0.0, m["variant"]))
    return out


def snapshot(con: sqlite3.Connection, band_lo: float, mode: str) -> np.ndarray | None:
    """(T, N, 3) snapshot positions of the first stored simulation of a band/mode, if any."""
    row = con.execute("SELECT s.shape, s.positions FROM snapshots s JOIN simulations m "
                      "ON s.sim_id = m.sim_id WHERE m.band_lo = ? AND m.mode = ? "
                      "ORDER BY m.sim_index LIMIT 1", (band_lo, mode)).fetchone()
    if row is None:
        return None
    shape = tuple(int(x) for x in row[0].split(","))
    return np.frombuffer(row[1], dtype=np.float32).reshape(shape)

"""The simulator's fleet over K worker processes: one MAVLink network, one clock, one truth.

A coordinator (the ``skylane simulator`` process) forks K workers; worker w is a
:class:`SimulatorServer` over a contiguous slice of the fleet, with the vehicles' fleet indices,
so vehicle i keeps sysid i + 1, TCP base_port + 10 i and ``vehicle_<i+1>.tlog``, as in one
process (and as ArduPilot SITL's ``-I i`` instances: ``libraries/AP_HAL_SITL/SITL_cmdline.cpp``
``SITL_State::_parse_command_line``, case 'I', ``_base_port += _instance * 10``).

Shared state lives in one anonymous ``MAP_SHARED`` mapping made before the fork (not a named
``multiprocessing.shared_memory`` block: nothing is left in /dev/shm if the coordinator is
SIGKILLed). Struct-of-arrays:

* ``wall0`` [s, CLOCK_MONOTONIC, system wide] — the wall time of simulated t = 0; simulated time
  is ``(now - wall0) * speedup``. Only the coordinator writes it: it moves it forward when the
  slowest worker lags (CPU starvation), the one place where slip is accounted.
* ``done`` (K,) — physics steps completed by each worker. A worker may take step s only when
  every worker has completed s - 1: no two workers are ever more than one step apart.
* ``checked`` — steps whose separation the coordinator has checked; ``pos`` (2, N, 3) [m ENU]
  and ``flying`` (2, N) are double-buffered by step parity, so step s may be written only once
  step s - 2 (same slot) is checked.
* ``radius`` (N,) [m].

Workers send their ground-truth records (terrain contacts) and final statistics through a pipe;
the coordinator detects losses of separation for every pair, in one worker or across two, and
writes the one ``ground_truth.jsonl``. A worker whose pipe closes (coordinator gone, even
SIGKILLed) stops; it also asks the kernel for SIGTERM at its parent's death.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import mmap
import multiprocessing as mp
import os
import signal
import threading
import time
from multiprocessing.connection import wait as wait_conns

import numpy as np

from companion.errors import FieldError, UserError
from simulator.mavlink import conformance
from simulator.mavlink.server import MAX_LAG_S, PHYSICS_DT_S, TICK_S, SimulatorServer

#: Vehicles from which ``--workers auto`` uses one worker per core (below, one process keeps
#: real time with most of a core to spare).
AUTO_MIN_VEHICLES = 60
#: Seconds between two looks at the coordinator's pipe from a worker's loop.
PIPE_CHECK_S = 0.1
#: A worker waits this long [s] for a peer (or the coordinator) before looking again.
PEER_WAIT_S = 0.001


def auto_workers(n_vehicles: int, cores: int | None = None) -> int:
    """``--workers auto``: one worker per core available to this process when there are more
    than :data:`AUTO_MIN_VEHICLES` vehicles, else 1 (the single-process path)."""
    cores = cores or len(os.sched_getaffinity(0))
    return max(1, min(cores, n_vehicles)) if n_vehicles > AUTO_MIN_VEHICLES else 1


def split(n: int, k: int) -> list[range]:
    """k contiguous fleet index ranges covering 0..n-1, sizes differing by at most one."""
    edges = np.linspace(0, n, k + 1).round().astype(int)
    return [range(int(a), int(b)) for a, b in itertools.pairwise(edges)]


class SharedFleet:
    """The struct-of-arrays block shared by the coordinator and its workers (see module doc)."""

    def __init__(self, n: int, k: int) -> None:
        sizes = {"wall0": (1, np.float64), "done": (k, np.int64), "checked": (1, np.int64),
                 "pos": ((2, n, 3), np.float64), "flying": ((2, n), np.uint8),
                 "radius": (n, np.float64)}
        total = sum(int(np.prod(s)) * np.dtype(d).itemsize + 8 for s, d in sizes.values())
        self._map = mmap.mmap(-1, total)  # anonymous, MAP_SHARED: inherited across fork
        offset = 0
        for name, (shape, dtype) in sizes.items():
            count = int(np.prod(shape))
            arr = np.frombuffer(self._map, dtype, count, offset).reshape(shape)
            setattr(self, name, arr)
            offset += count * np.dtype(dtype).itemsize + 8  # 8-byte aligned next field
        self.wall0[0] = np.inf  # not started: no step is due

    def publish(self, w: int, lo: int, step: int, air) -> None:
        """Worker ``w`` (fleet indices from ``lo``) has completed physics step ``step``: its
        positions and airborne flags into the step's slot, then the step count (readers look
        at ``done`` first, so the data is in place before it is announced)."""
        n = len(air.flying)
        slot = step % 2
        self.pos[slot, lo:lo + n] = air.state[:, :3]
        self.flying[slot, lo:lo + n] = air.flying
        self.done[w] = step


class WorkerClock:
    """The external clock of a worker's :class:`SimulatorServer` (its ``clock`` hook)."""

    def __init__(self, shared: SharedFleet, speedup: float, conn) -> None:
        self.shared = shared
        self.speed = speedup
        self.conn = conn
        self._next_check = 0.0

    def _allowed(self) -> float:
        """Simulated time [s] up to which physics may run now: the wall clock, held back to
        at most one step ahead of the slowest worker and two of the separation check (half a
        step of margin: the server sums its step times)."""
        sh = self.shared
        wall = (time.monotonic() - sh.wall0[0]) * self.speed
        peers = (int(sh.done.min()) + 1.5) * PHYSICS_DT_S
        check = (int(sh.checked[0]) + 2.5) * PHYSICS_DT_S
        return min(wall, peers, check)

    def now(self) -> float:
        """Simulated time [s] for the server's loop; KeyboardInterrupt (the loop's clean way
        out) once the coordinator says stop or its pipe is closed."""
        t = time.monotonic()
        if t >= self._next_check:
            self._next_check = t + PIPE_CHECK_S
            try:
                stop = self.conn.poll() and self.conn.recv() == "stop"
            except (EOFError, OSError):
                stop = True
            if stop:
                raise KeyboardInterrupt
        return self._allowed()

    def wait_s(self, next_step: float) -> float:
        """Wall seconds the server may sleep in its selector before ``next_step`` [s sim]."""
        allowed = self._allowed()
        wall_due = (self.shared.wall0[0] + next_step / self.speed) - time.monotonic()
        if allowed < next_step and wall_due <= 0:
            return PEER_WAIT_S  # due, but a peer or the checker is behind: look again soon
        return max(0.0, min(wall_due, TICK_S / self.speed))


def _die_with_parent(parent: int) -> None:
    """SIGTERM this worker when the coordinator dies (Linux prctl PR_SET_PDEATHSIG)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the pipe check still stops the worker
        pass
    if os.getppid() != parent:  # it died before the request was in place
        os._exit(0)


def _worker(w: int, lo: int, specs, config, terrain, shared: SharedFleet, conn, prepare,
            parent: int) -> None:
    """One worker process: serve ``specs`` (fleet indices lo..) until told to stop."""
    _die_with_parent(parent)

    def _stop(_sig, _frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _stop)
    # Ctrl-C reaches the whole process group: the coordinator stops the workers through
    # their pipes, so that none is interrupted halfway through sending a message
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    server = None
    try:
        clock = WorkerClock(shared, config.speedup, conn)

        def sink(srv) -> None:
            shared.publish(w, lo, round(srv.t / PHYSICS_DT_S), srv.air)

        server = SimulatorServer(specs, config, terrain, index_offset=lo, clock=clock,
                                 step_sink=sink, truth_sink=lambda r: conn.send(("truth", r)))
        if prepare is not None:
            prepare(server)
        shared.radius[lo:lo + len(specs)] = server.air.radius
        shared.publish(w, lo, 0, server.air)
        conn.send(("ready", os.getpid()))
        start = conn.recv()
        if not (isinstance(start, tuple) and start[0] == "start"):
            return  # stopped before the clock started (another worker failed to start)
        stats = server.run(start[1])
        stats["pid"] = os.getpid()
        conn.send(("stats", stats))
    except UserError as exc:
        _send(conn, ("error", str(exc)))
    except KeyboardInterrupt:
        pass
    except (EOFError, BrokenPipeError):
        pass  # the coordinator is gone
    except Exception as exc:  # reported by the coordinator, which then fails
        _send(conn, ("error", f"worker {w} (vehicles {lo + 1}..{lo + len(specs)}): {exc!r}"))
    finally:
        if server is not None:
            server.close()


def _send(conn, item) -> None:
    try:
        conn.send(item)
    except OSError:
        pass


class WorkerFleet:
    """The coordinator: K worker processes serving ``specs`` as one fleet; :meth:`run` and
    :meth:`close` as :class:`SimulatorServer`'s.

    ``prepare(server)`` runs in each worker on its server before the clock starts (the
    benchmark puts every vehicle in the air with it).
    """

    def __init__(self, specs, config, terrain, workers: int, prepare=None) -> None:
        n = len(specs)
        if not specs:
            raise FieldError("vehicles", "at least one vehicle is needed")
        if n > 254:
            raise FieldError("vehicles", f"at most 254 vehicles (one MAVLink sysid each), got {n}")
        if not 1 <= workers <= n:
            raise FieldError("workers", f"between 1 and the number of vehicles ({n}), "
                            f"got {workers}")
        specs = [s if s.sysid is not None else dataclasses.replace(s, sysid=i + 1)
                 for i, s in enumerate(specs)]
        self.n = n
        self.sysids = [s.sysid for s in specs]
        self.config = config
        self.ranges = split(n, workers)
        self.shared = SharedFleet(n, workers)
        self.truth_events: list[dict] = []
        self.truth_log = None
        self.overlaps: set[tuple[int, int]] = set()
        self.time_slipped = 0.0
        self.pids: list[int] = []
        ctx = mp.get_context("fork")  # the terrain and vehicle classes are inherited, not sent
        self.conns, self.procs = [], []
        try:
            # the last worker starts once the others listen: as in one process, the last
            # vehicle's port accepting connections means that every port does
            last = len(self.ranges) - 1
            for w, r in enumerate(self.ranges):
                if w == last:
                    self._ready(range(last))
                ours, theirs = ctx.Pipe()
                p = ctx.Process(target=_worker, name=f"skylane-sim-worker-{w}",
                                args=(w, r.start, specs[r.start:r.stop], config, terrain,
                                      self.shared, theirs, prepare, os.getpid()),
                                daemon=True)
                p.start()
                theirs.close()
                self.conns.append(ours)
                self.procs.append(p)
            self._ready([last])
        except BaseException:
            self.close()
            raise
        if config.log_dir is not None:
            self.truth_log = open(config.log_dir / "ground_truth.jsonl", "a")

    def _ready(self, workers) -> None:
        """Wait until each of ``workers`` has opened its endpoints (or say why not)."""
        for w in workers:
            kind, value = self._recv(w, self.conns[w], timeout=300.0)
            if kind != "ready":
                raise UserError(value) if kind == "error" else \
                    RuntimeError(f"simulator worker {w}: {kind} {value}")
            self.pids.append(value)

    def _recv(self, w: int, conn, timeout: float):
        if not conn.poll(timeout):
            return "timeout", "no answer"
        try:
            return conn.recv()
        except (EOFError, OSError):  # the worker is gone (a socket pair: EOF or a reset)
            self.procs[w].join(1.0)
            return "exit", f"worker {w} (vehicles {self.ranges[w].start + 1}.." \
                           f"{self.ranges[w].stop}) exited with code {self.procs[w].exitcode}"

    # -- ground truth ------------------------------------------------------------------------

    def _truth(self, record: dict) -> None:
        self.truth_events.append(record)
        if self.truth_log is not None:
            self.truth_log.write(json.dumps(record) + "\n")
            self.truth_log.flush()

    def _check(self, step: int) -> None:
        """Losses of separation at physics step ``step`` over the whole fleet (pairs within
        one worker and across workers alike), as :meth:`SimulatorServer._physics` records
        them in one process: a record when a pair starts to overlap."""
        from companion.avoidance.conflicts import overlap_pairs

        sh = self.shared
        slot = step % 2
        fly = np.flatnonzero(sh.flying[slot])
        pairs = overlap_pairs(np.ascontiguousarray(sh.pos[slot, fly]), sh.radius[fly]) \
            if len(fly) else np.zeros((0, 2), dtype=np.int64)
        now = {(int(fly[a]), int(fly[b])) for a, b in pairs}
        for a, b in sorted(now - self.overlaps):
            self._truth({"t": round(step * PHYSICS_DT_S, 3), "event": "loss_of_separation",
                         "sysids": [self.sysids[a], self.sysids[b]]})
        self.overlaps = now
        sh.checked[0] = step

    # -- loop --------------------------------------------------------------------------------

    def run(self, duration: float | None = None) -> dict:
        """Start the clock, serve until ``duration`` simulated seconds (forever if None) or
        a stop (SIGINT / Ctrl-C, SIGTERM); returns the fleet's statistics.

        The signals only raise a flag while the loop runs: an exception raised in the middle
        of reading a worker's message would leave the rest of it in the pipe."""
        asked = []
        previous = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, lambda _s, _f: asked.append(True))
        try:
            return self._loop(duration, asked)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def _loop(self, duration: float | None, asked: list) -> dict:
        sh = self.shared
        speed = self.config.speedup
        cpu0, wall_start = time.process_time(), time.monotonic()
        stats: dict[int, dict] = {}
        errors: list[str] = []
        live = dict(enumerate(self.conns))
        deadline = None  # once stopping: when to stop waiting for the workers' statistics
        sh.wall0[0] = time.monotonic()
        for conn in self.conns:
            _send(conn, ("start", duration))  # a worker already gone is found in the loop
        while live and (deadline is None or time.monotonic() < deadline):
            if asked and deadline is None:
                deadline = self._stop_all()
            try:
                for conn in wait_conns(list(live.values()), timeout=0.005):
                    w = self.conns.index(conn)
                    kind, value = self._recv(w, conn, 0)
                    if kind == "truth":
                        self._truth(value)
                        continue
                    del live[w]
                    if kind == "stats":
                        stats[w] = value
                        continue
                    errors.append(str(value))
                    if deadline is None:  # one worker failed: stop the others
                        deadline = self._stop_all()
                self._check_done()
                lag = (time.monotonic() - sh.wall0[0]) * speed \
                    - (int(sh.done.min()) + 1) * PHYSICS_DT_S
                if lag > MAX_LAG_S:  # a worker is CPU-starved: slow simulated time down
                    slip = lag - MAX_LAG_S
                    sh.wall0[0] += slip / speed
                    self.time_slipped += slip
            except KeyboardInterrupt:
                if deadline is None:
                    deadline = self._stop_all()
        self._check_done()
        wall = time.monotonic() - wall_start
        cpu = 100 * (time.process_time() - cpu0) / wall if wall > 0 else 0.0
        if errors and not stats:
            raise RuntimeError("simulator workers failed: " + "; ".join(errors))
        return self._summary(stats, wall, cpu, errors)

    def _check_done(self) -> None:
        """Check separation at every step all workers have completed since the last check."""
        for step in range(int(self.shared.checked[0]) + 1, int(self.shared.done.min()) + 1):
            self._check(step)

    def _stop_all(self) -> float:
        """Ask every worker to stop; returns until when to wait for them [s monotonic]."""
        for conn in self.conns:
            _send(conn, "stop")
        return time.monotonic() + 15.0

    def _summary(self, stats: dict[int, dict], wall: float, cpu: float, errors) -> dict:
        per = [{"process": "coordinator", "pid": os.getpid(), "cpu_percent": round(cpu, 1)}]
        for w, r in enumerate(self.ranges):
            s = stats.get(w, {})
            per.append({"process": f"worker {w}", "pid": self.pids[w] if w < len(self.pids)
                        else None, "vehicles": [r.start + 1, r.stop],
                        "cpu_percent": s.get("cpu_percent"),
                        "realtime_factor": s.get("realtime_factor")})
        got = list(stats.values())
        sim = min((s["sim_s"] for s in got), default=0.0)
        return {"vehicles": self.n, "workers": len(self.ranges), "sim_s": sim,
                "time_slipped_s": round(self.time_slipped, 3), "wall_s": round(wall, 3),
                "realtime_factor": min((s["realtime_factor"] for s in got), default=0.0),
                "cpu_percent": round(sum(p["cpu_percent"] or 0.0 for p in per), 1),
                "cpu_per_process": per,
                "messages_per_s": round(sum(s["messages_per_s"] for s in got), 1),
                "ground_truth_events": len(self.truth_events),
                "conformance": conformance.merge([s["conformance"] for s in got
                                                  if "conformance" in s]),
                **({"worker_errors": errors} if errors else {})}

    def close(self) -> None:
        """Stop and reap every worker (SIGKILL after 10 s), close the ground-truth log."""
        self._stop_all()
        deadline = time.monotonic() + 10.0
        for p in self.procs:
            p.join(max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.kill()
                p.join(5.0)
        for conn in self.conns:
            conn.close()
        if self.truth_log is not None:
            self.truth_log.close()
            self.truth_log = None

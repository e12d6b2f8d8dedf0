"""The endpoint runner: a simulator process (``python -m companion.cli simulator``) fuzzed on
every vehicle's TCP endpoint and its UDP out link to a GCS, while a prober process keeps asking
every vehicle; after phase A every vehicle's MAVLink-visible state is compared with the state
before, after phase B it must be sane, and valid traffic must still be served at the end."""

from __future__ import annotations

import multiprocessing
import random
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from .gcs import Client, _after, _prepare, _prober, _sane, snapshot
from .report import _ok, _summary
from .sockets import Abort, FuzzSocket, _barrier, _pump, _udp_sources, _wait_ports
from .stream import INVALID_SHARE, Stream, draw_category


def run_endpoints(frames: int, seed: int, vehicles: int = 2, speedup: float = 4.0,
                  udp: bool = True, signing_key: bytes | None = None,
                  hang_timeout: float = 5.0, progress=None) -> dict:
    """Fuzz a simulator process on all its endpoints; see the package docstring."""
    from simulator import sitl

    t0 = time.monotonic()
    r = random.Random(seed)
    summary = _summary("endpoints", seed, signing_key)
    base = sitl.free_base_port(vehicles, start=33000)
    ports = [base + 10 * i for i in range(vehicles)]
    tmp = Path(tempfile.mkdtemp(prefix="fuzz_mavlink_"))
    sim = _Simulator(vehicles, base, speedup, udp, signing_key, tmp)
    run = _EndpointRun(r, summary, sim, ports, signing_key, hang_timeout, progress, t0)
    n_invalid = int(frames * INVALID_SHARE)
    try:
        run.fuzz(n_invalid, frames - n_invalid)
    except Abort:
        summary["after_fuzz_ok"] = False
    except (ConnectionError, OSError) as exc:
        summary["crashes"] += 1
        summary["crash_details"].append(repr(exc))
        summary["after_fuzz_ok"] = False
    finally:
        run.close_sockets()
        sim.stop(summary)
        shutil.rmtree(tmp, ignore_errors=True)  # (the simulator's stderr is in the summary)
    run.add_totals(n_invalid, frames - n_invalid)
    return summary


class _Simulator:
    """The simulator process under fuzz (started here), its stderr in ``tmp`` and, with
    ``udp``, the GCS socket its vehicles send their telemetry to."""

    def __init__(self, vehicles: int, base: int, speedup: float, udp: bool,
                 signing_key: bytes | None, tmp: Path) -> None:
        self.gcs = None
        cmd = [sys.executable, "-m", "companion.cli", "simulator", "--vehicles", str(vehicles),
               "--base-port", str(base), "--speedup", str(speedup), "--no-terrain"]
        if udp:
            self.gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.gcs.bind(("127.0.0.1", 0))
            self.gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            cmd += ["--gcs", f"udp:127.0.0.1:{self.gcs.getsockname()[1]}"]
        if signing_key is not None:
            (tmp / "key.bin").write_bytes(signing_key)
            cmd += ["--signing-key", str(tmp / "key.bin")]
        self.err = open(tmp / "simulator.stderr", "w+")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=self.err)

    def stop(self, summary: dict) -> None:
        """SIGTERM (then SIGKILL, a hang); a simulator that had died, exits badly or printed a
        traceback is a crash."""
        alive = self.proc.poll() is None
        self.proc.terminate()
        try:
            code = self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait()
            summary["hangs"] += 1
            summary["hang_details"].append("simulator did not stop on SIGTERM")
        self.err.seek(0)
        text = self.err.read()
        self.err.close()
        if not alive or code not in (0, -15) or "Traceback" in text:
            summary["crashes"] += 1
            summary["crash_details"].append(
                {"exit": code, "alive_at_end": alive, "stderr": text[-3000:]})
        summary["simulator_exit"] = code
        if self.gcs is not None:
            self.gcs.close()


@dataclass
class _EndpointRun:
    """One fuzz of a started simulator: the fuzzer's sockets, the frames and units sent so far
    and the prober's statistics of each phase, all into ``summary``."""

    r: random.Random
    summary: dict
    sim: _Simulator
    ports: list[int]
    key: bytes | None
    hang_timeout: float
    progress: Callable[[str], None] | None
    t0: float
    socks: list[FuzzSocket] = field(default_factory=list)
    sent: int = 0
    units: int = 0
    probes: dict[str, dict] = field(default_factory=dict)
    ctx: multiprocessing.context.BaseContext = field(
        default_factory=lambda: multiprocessing.get_context("fork"))

    def inspect(self, what) -> dict:
        """``what(client, sysid)`` for every vehicle on fresh connections."""
        out = {}
        for k, port in enumerate(self.ports):
            c = Client(port, self.key, link_id=150 + k)
            try:
                out[k + 1] = what(c, k + 1)
            finally:
                c.close()
        return out

    def fuzz(self, n_invalid: int, n_hostile: int) -> None:
        """Prepare the vehicles, run both phases with their checks, then valid traffic."""
        _wait_ports(self.sim.proc, self.ports)
        self._open_sockets()
        toggles = self.inspect(_prepare)
        before = self.inspect(snapshot)
        for phase, budget in (("A", n_invalid), ("B", n_hostile)):
            self._phase(phase, budget, toggles)
            if phase == "A":
                self._compare(before, self.inspect(snapshot))
            else:
                self._check_sanity(self.inspect(snapshot))
        self.summary["after_fuzz_ok"] = all(
            self.inspect(lambda c, s: _after(c, s, self.summary)).values())

    def _open_sockets(self) -> None:
        """A socket on every vehicle's TCP endpoint and, with a GCS socket, on its UDP link."""
        r, key, gcs = self.r, self.key, self.sim.gcs
        for k, port in enumerate(self.ports):
            self.socks.append(FuzzSocket(Stream(r, k + 1, key, link_id=1 + k), port))
        if gcs is not None:
            for addr, sysid in sorted(_udp_sources(gcs, len(self.ports)).items()):
                self.socks.append(FuzzSocket(Stream(r, sysid, key, link_id=50 + sysid,
                                                    datagrams=True), udp=gcs, addr=addr))

    def _phase(self, phase: str, budget: int, toggles: dict) -> None:
        """``budget`` frames of ``phase``, all read by the simulator, with a prober running."""
        here, there = self.ctx.Pipe(duplex=False)
        stop = self.ctx.Event()
        prober = self.ctx.Process(target=_prober, args=(self.ports, self.key, toggles,
                                                        self.hang_timeout, there, stop),
                                  daemon=True)
        prober.start()
        try:
            self._send(phase, budget)
            for fs in self.socks:
                self.pump(until_empty=fs)
            _barrier(self.socks, self.summary, self.hang_timeout)
        finally:
            self._collect_prober(phase, here, prober, stop)

    def _send(self, phase: str, budget: int) -> None:
        r, counts = self.r, self.summary["categories"]
        end = self.sent + budget
        while self.sent < end:
            fs = r.choices(self.socks, weights=[1.0 if s.udp is None else 0.3
                                                for s in self.socks])[0]
            cat = draw_category(r, phase, self.key is not None, tcp=fs.udp is None)
            if cat == "churn":
                self._churn(fs)
                continue
            unit, n = fs.stream.unit(cat)
            fs.queue(unit)
            counts[cat] = counts.get(cat, 0) + n
            self.sent += n
            self.units += 1
            if fs.pending() > 1 << 16 or self.units % 16 == 0:
                self.pump()
            if self.progress and self.units % 20000 == 0:
                self.progress(f"{self.sent} frames, {time.monotonic() - self.t0:.0f} s")

    def _churn(self, fs: FuzzSocket) -> None:
        """Hang up in the middle of a frame, come back."""
        fs.queue(fs.stream.unit("truncated")[0])
        self.pump(until_empty=fs)
        fs.sock.close()
        fs.connect()
        counts = self.summary["categories"]
        counts["churn"] = counts.get("churn", 0) + 1

    def pump(self, until_empty: FuzzSocket | None = None) -> None:
        _pump(self.socks, self.sim.proc, self.summary, self.hang_timeout, until_empty)

    def _collect_prober(self, phase: str, here, prober, stop) -> None:
        """Stop the prober and add its hangs and errors to the summary."""
        summary = self.summary
        stop.set()
        stats = here.recv() if here.poll(self.hang_timeout * 3 + 10) else \
            {"errors": ["prober sent no statistics"]}
        prober.join(10)
        if prober.is_alive():
            prober.kill()
        self.probes[phase] = stats
        summary["hangs"] += stats.get("hangs", 0)
        summary["hang_details"] += stats.get("hang_details", [])
        if stats.get("errors"):
            summary["hangs"] += 1
            summary["hang_details"] += [f"prober: {e}" for e in stats["errors"]]

    def _compare(self, before: dict, after: dict) -> None:
        """Every snapshot field of every vehicle as before phase A."""
        summary = self.summary
        for s, snap in before.items():
            for field_, v in snap.items():
                if after[s][field_] != v:
                    summary["state_changes"] += 1
                    summary["state_change_details"].append(
                        {"vehicle": s, "field": field_, "before": v, "after": after[s][field_]})

    def _check_sanity(self, snapshots: dict) -> None:
        for s, snap in snapshots.items():
            for problem in _sane(snap, s):
                self.summary["sanity_failures"] += 1
                self.summary["sanity_details"].append(f"vehicle {s}: {problem}")

    def close_sockets(self) -> None:
        for fs in self.socks:
            if fs.sock is not None:
                fs.sock.close()

    def add_totals(self, n_invalid: int, n_hostile: int) -> None:
        """Frames, units, endpoints, the prober's counts and latencies, duration, verdict."""
        summary, probes, sent, socks = self.summary, self.probes, self.sent, self.socks
        summary.update(frames=sent, units=self.units,
                       redrawn=sum(s.stream.redrawn for s in socks),
                       phase_frames={"invalid": n_invalid, "hostile": n_hostile},
                       endpoints={"tcp": self.ports, "udp": len(socks) - len(self.ports)},
                       bytes_received=sum(s.rx for s in socks))
        for key_ in ("param_reads", "mode_changes"):
            summary[key_] = sum(p.get(key_, 0) for p in probes.values())
        summary["max_latency_s"] = {
            kind: round(max([p.get(f"max_{kind}_s", 0.0) for p in probes.values()] or [0.0]), 3)
            for kind in ("param_read", "mode_change")}
        summary["max_heartbeat_gap_s"] = round(
            max([p.get("max_heartbeat_gap_s", 0.0) for p in probes.values()] or [0.0]), 3)
        summary["duration_s"] = round(time.monotonic() - self.t0, 2)
        summary["frames_per_s"] = round(sent / max(summary["duration_s"], 1e-9))
        summary["ok"] = _ok(summary)

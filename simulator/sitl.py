"""``skylane sitl``: the whole stack on one machine — the simulator process and the companion
process, two real OS processes talking MAVLink over loopback — flown to the end of a mission."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from companion.errors import UserError


def free_base_port(n: int, start: int = 23000) -> int:
    """A base port with n free TCP ports on 127.0.0.1 at steps of 10 (vehicle i: base + 10 i)."""
    for base in range(start, 60000, 113):
        ok = True
        for i in range(n):
            with socket.socket() as s:
                try:
                    s.bind(("127.0.0.1", base + 10 * i))
                except OSError:
                    ok = False
                    break
        if ok:
            return base
    raise UserError("no free TCP ports on 127.0.0.1 for the simulated vehicles")


def _terminated(signum, frame) -> None:
    raise UserError("skylane sitl: terminated (simulator and companion stopped)")


def _cpu_s(proc: subprocess.Popen) -> float:
    """Wait for a child and return its CPU time [s] (user + system, from wait4)."""
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return usage.ru_utime + usage.ru_stime


def _drain(stream, keep: list[str], progress) -> threading.Thread:
    """Read a child's stderr to the end in a thread (a full pipe would stall the child):
    progress lines are rendered, anything else kept (the last lines explain a failure)."""
    from companion.progress import relay

    def run() -> None:
        for line in stream:
            if progress is None or not relay(line.strip(), progress):
                keep.append(line.rstrip())
                del keep[:-50]

    thread = threading.Thread(target=run, name="skylane-sitl-stderr", daemon=True)
    thread.start()
    return thread


def _last_json(text: str) -> dict | None:
    try:
        value = json.loads(text.strip().splitlines()[-1])
    except (ValueError, IndexError):
        return None
    return value if isinstance(value, dict) else None


def run_sitl(mission: str | os.PathLike, *, terrain: str | None = None, speedup: float = 4.0,
             log_dir: str | os.PathLike | None = None, timeout_s: float = 1800.0,
             impair=None, record: str | os.PathLike | None = None,
             signing_key: str | os.PathLike | None = None, progress=None,
             workers: int | str = "auto", frame: str | None = None,
             environment=None, gcs: list[str] | None = None) -> dict:
    """Start the simulator and the companion, fly ``mission``, stop both, summarise.

    ``impair`` (:class:`simulator.netem.Impairment`) puts a degraded-link proxy between them;
    ``record`` has the companion save a Rerun recording (its estimates and decisions);
    ``signing_key`` (a key file) turns on MAVLink 2 signing on both sides; ``progress``
    (:mod:`companion.progress`) renders the companion's progress; ``workers``: the
    simulator's processes (``skylane simulator --workers``); ``frame`` (plane, quadplane,
    copter) makes every vehicle run that firmware. Both children run in
    their own sessions: a Ctrl-C reaches this process only, which stops the companion with
    SIGTERM (it leaves every airborne vehicle in a safe state and says which), then the
    simulator. ``gcs``: ``udp:HOST:PORT`` ground stations routed through the companion
    (``skylane companion --gcs``). The companion's own tlog is ``companion.tlog`` in the
    log folder, beside the simulator's ``vehicle_<sysid>.tlog``. ``environment``
    (:class:`simulator.environment.Environment`) is the simulated world's wind, GPS and
    mismatch; None = :data:`simulator.environment.SITL_DEFAULT`
    (moderate wind and mismatch: the companion is not flown against its own model).
    """
    from companion.mission import load_mission
    from companion.progress import NoProgress
    from simulator.environment import SITL_DEFAULT, environment_argv

    progress = progress or NoProgress()
    n = len(load_mission(mission).vehicles)  # fails early, with the file's own error
    world = environment_argv(SITL_DEFAULT if environment is None else environment)
    both = _common_argv(terrain, signing_key)
    # the simulator runs that firmware; the companion plans for it (the frame's class where
    # a vehicle's class flies another) and checks each vehicle's HEARTBEAT says the same
    firmware = ["--frame", frame] if frame is not None else []
    logs = Path(log_dir) if log_dir is not None else Path(tempfile.mkdtemp(prefix="skylane-"))
    logs.mkdir(parents=True, exist_ok=True)
    progress.stage(f"starting the simulator: {n} vehicles, {speedup}x real time")
    sim, sim_err, base = _start_simulator(mission, n, speedup, logs, workers,
                                          [*both, *firmware, *world])
    wall0 = time.monotonic()
    comp = proxy = None
    previous = _swap_sigterm(_terminated)  # stop both children, never orphan them
    try:
        _wait_for_port(sim, sim_err, base + 10 * (n - 1))  # the last vehicle's
        ports = [base + 10 * i for i in range(n)]
        if impair is not None:
            proxy, ports = _link_proxy(ports, base, impair, speedup)
        comp = _spawn(["companion", str(mission),
                       *(a for port in ports for a in ("--connect", f"tcp:127.0.0.1:{port}")),
                       *both, *(["--record", str(record)] if record is not None else []),
                       *(a for url in gcs or () for a in ("--gcs", url)),
                       "--tlog", str(logs / "companion.tlog"), *firmware, "--json",
                       "--progress", "jsonl", "--timeout", str(timeout_s)],
                      stdout=subprocess.PIPE)
        summary = _companion_summary(comp, progress, timeout_s)
    finally:
        sim_cpu = _stop(sim, comp, proxy, progress, previous)
    summary.update(_outcome(logs, summary, wall0, sim_cpu))
    if proxy is not None:
        summary["link"] = dict(proxy.stats)
    return summary


def _common_argv(terrain: str | None, signing_key: str | os.PathLike | None) -> list[str]:
    """The arguments both children take: the terrain and the signing key (a bad key file
    fails here, before anything is made)."""
    argv = ["--terrain", str(terrain)] if terrain else []
    if signing_key is not None:
        from companion.mavlink.signing import read_signing_key

        read_signing_key(signing_key)
        argv += ["--signing-key", str(signing_key)]
    return argv


def _start_simulator(mission, n: int, speedup: float, logs: Path, workers,
                     argv: list[str]) -> tuple[subprocess.Popen, list[str], int]:
    """The simulator process for ``n`` vehicles, on ports of its own: (the process, the
    list its stderr is drained into, its base port)."""
    # a start of our own: two runs at once on one machine (CI jobs, engineers) both found 23000
    # free before either simulator bound it, and the second companion flew the first run's
    # vehicles (a crossing plane sent to head-on's 60 m hit a tower)
    base = free_base_port(n, start=23000 + 113 * (os.getpid() % 200))
    sim = _spawn(["simulator", "--mission", str(mission), "--base-port", str(base), "--speedup",
                  str(speedup), "--log-dir", str(logs), "--workers", str(workers), *argv],
                 stdout=subprocess.DEVNULL)
    sim_err: list[str] = []
    _drain(sim.stderr, sim_err, None)
    return sim, sim_err, base


def _spawn(argv: list[str], stdout) -> subprocess.Popen:
    """A ``skylane`` child in its own session (a Ctrl-C reaches this process only), its
    stderr piped to be drained."""
    return subprocess.Popen([sys.executable, "-m", "companion.cli", *argv], stdout=stdout,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def _swap_sigterm(handler):
    """Set SIGTERM's handler to ``handler`` and return the one it replaces (only the main
    thread may: elsewhere nothing changes and None is returned)."""
    if threading.current_thread() is not threading.main_thread():
        return None
    previous = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, handler)
    return previous


def _wait_for_port(sim: subprocess.Popen, sim_err: list[str], port: int) -> None:
    """Wait until the simulator accepts connections on ``port`` (up to 120 s)."""
    deadline = time.monotonic() + 120
    while True:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        if sim.poll() is not None or time.monotonic() > deadline:
            time.sleep(0.2)  # its last words
            raise UserError(f"simulator did not start: {' '.join(sim_err)[-300:]}")
        time.sleep(0.2)


def _link_proxy(ports: list[int], base: int, impair, speedup: float):
    """A degraded-link proxy in front of the vehicles' ``ports``: (the proxy, the ports the
    companion connects to instead)."""
    from simulator.netem import LinkProxy

    n = len(ports)
    front = free_base_port(n, start=base + 10 * n + 7)
    fronts = [front + 10 * i for i in range(n)]
    return LinkProxy(fronts, ports, impair, speedup).start(), fronts


def _companion_summary(comp: subprocess.Popen, progress, timeout_s: float) -> dict:
    """Wait for the companion to finish (its progress rendered meanwhile) and return its
    JSON summary."""
    comp_err: list[str] = []
    drain = _drain(comp.stderr, comp_err, progress)
    # its summary is one line at the end: the pipe cannot fill before it exits
    comp.wait(timeout=timeout_s + 900)  # + preparation (planning, kernels)
    drain.join(timeout=5)
    summary = _last_json(comp.stdout.read())
    if comp.returncode not in (0, 1) or summary is None:
        raise UserError(f"companion failed: {comp_err[-1:]}")
    return summary


def _stop(sim: subprocess.Popen, comp: subprocess.Popen | None, proxy, progress,
          previous) -> float:
    """Stop the companion first (it leaves airborne vehicles in a safe state), close the
    progress, give SIGTERM back its ``previous`` handler, close the link proxy, stop the
    simulator; its CPU time [s]."""
    if comp is not None and comp.poll() is None:
        _stop_companion(comp, progress)
    progress.close()
    _swap_sigterm(previous)
    if proxy is not None:
        proxy.close()
    return _stop_simulator(sim)


def _stop_companion(comp: subprocess.Popen, progress) -> None:
    """SIGTERM the companion (it leaves airborne vehicles in a safe state) and say which it
    left so; killed if it takes over 30 s."""
    comp.send_signal(signal.SIGTERM)
    try:
        comp.wait(timeout=30)
    except subprocess.TimeoutExpired:
        comp.kill()
    stopped = _last_json(comp.stdout.read() or "")
    if stopped is not None and stopped.get("left_safe") is not None:
        safe = ", ".join(f"{k} ({v})" for k, v in stopped["left_safe"].items())
        progress.stage(f"companion stopped; left in a safe state: {safe or 'none'}")


def _stop_simulator(sim: subprocess.Popen) -> float:
    """SIGTERM the simulator if it still runs; its CPU time [s] (0 if already reaped)."""
    if sim.poll() is None:
        sim.send_signal(signal.SIGTERM)
    try:
        return _cpu_s(sim)
    except ChildProcessError:
        return 0.0


def _jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.open()] if path.exists() else []


def _outcome(logs: Path, summary: dict, wall0: float, sim_cpu: float) -> dict:
    """What the run adds to the companion's summary: the simulator's ground truth and
    conformance log, the CPU and wall time, the log files."""
    from simulator.mavlink.conformance import summarise

    truth = _jsonl(logs / "ground_truth.jsonl")
    # what the companion sent that the real firmware would refuse or ignore (the simulator
    # appends every entry to conformance.jsonl as it happens)
    entries = _jsonl(logs / "conformance.jsonl")
    return {
        "conformance": summarise(entries),
        "terrain_collisions": sum(e["event"] == "terrain_collision" for e in truth),
        "losses_of_separation": sum(e["event"] == "loss_of_separation" for e in truth),
        "traffic_losses_of_separation": sum(e["event"] == "traffic_loss_of_separation"
                                            for e in truth),
        "sitl_wall_s": round(time.monotonic() - wall0, 2),
        "simulator_cpu_s": round(sim_cpu, 2),
        "companion_cpu_s": round(float(summary.get("cpu_s", 0.0)), 2),
        "log_dir": str(logs), "tlogs": sorted(p.name for p in logs.glob("vehicle_*.tlog")),
        "companion_tlog": "companion.tlog",
    }

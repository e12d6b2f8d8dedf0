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
    extra = ["--terrain", str(terrain)] if terrain else []
    world = environment_argv(SITL_DEFAULT if environment is None else environment)
    # the simulator runs that firmware; the companion plans for it (the frame's class where
    # a vehicle's class flies another) and checks each vehicle's HEARTBEAT says the same
    sim_extra = ["--frame", frame] if frame is not None else []
    if signing_key is not None:
        from companion.mavlink.signing import read_signing_key

        read_signing_key(signing_key)  # a bad key file fails here, before anything is made
        extra += ["--signing-key", str(signing_key)]
    logs = Path(log_dir) if log_dir is not None else Path(tempfile.mkdtemp(prefix="skylane-"))
    logs.mkdir(parents=True, exist_ok=True)
    # a start of our own: two runs at once on one machine (CI jobs, engineers) both found 23000
    # free before either simulator bound it, and the second companion flew the first run's
    # vehicles (a crossing plane sent to head-on's 60 m hit a tower)
    base = free_base_port(n, start=23000 + 113 * (os.getpid() % 200))
    cli = [sys.executable, "-m", "companion.cli"]
    progress.stage(f"starting the simulator: {n} vehicles, {speedup}x real time")
    sim = subprocess.Popen([*cli, "simulator", "--mission", str(mission), "--base-port",
                            str(base), "--speedup", str(speedup), "--log-dir", str(logs),
                            "--workers", str(workers), *extra, *sim_extra, *world],
                           stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, text=True, start_new_session=True)
    sim_err: list[str] = []
    _drain(sim.stderr, sim_err, None)
    comp_err: list[str] = []
    summary = None
    wall0 = time.monotonic()
    comp = None
    proxy = None
    previous = signal.getsignal(signal.SIGTERM)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminated)  # stop both children, never orphan them
    try:
        deadline = time.monotonic() + 120
        while True:  # wait until the last vehicle's port accepts connections
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", base + 10 * (n - 1))) == 0:
                    break
            if sim.poll() is not None or time.monotonic() > deadline:
                time.sleep(0.2)  # its last words
                raise UserError(f"simulator did not start: {' '.join(sim_err)[-300:]}")
            time.sleep(0.2)
        ports = [base + 10 * i for i in range(n)]
        if impair is not None:
            from simulator.netem import LinkProxy

            front = free_base_port(n, start=base + 10 * n + 7)
            proxy = LinkProxy([front + 10 * i for i in range(n)], ports, impair,
                              speedup).start()
            ports = [front + 10 * i for i in range(n)]
        urls = [a for i in range(n) for a in ("--connect", f"tcp:127.0.0.1:{ports[i]}")]
        if record is not None:
            extra = [*extra, "--record", str(record)]
        extra += [a for url in gcs or () for a in ("--gcs", url)]
        extra += ["--tlog", str(logs / "companion.tlog")]
        comp = subprocess.Popen([*cli, "companion", str(mission), *urls, *extra, *sim_extra,
                                 "--json",
                                 "--progress", "jsonl", "--timeout", str(timeout_s)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)
        drain = _drain(comp.stderr, comp_err, progress)
        # its summary is one line at the end: the pipe cannot fill before it exits
        comp.wait(timeout=timeout_s + 900)  # + preparation (planning, kernels)
        drain.join(timeout=5)
        summary = _last_json(comp.stdout.read())
        if comp.returncode not in (0, 1) or summary is None:
            raise UserError(f"companion failed: {comp_err[-1:]}")
    finally:
        if comp is not None and comp.poll() is None:
            comp.send_signal(signal.SIGTERM)  # it leaves airborne vehicles in a safe state
            try:
                comp.wait(timeout=30)
            except subprocess.TimeoutExpired:
                comp.kill()
            stopped = _last_json(comp.stdout.read() or "")
            if stopped is not None and stopped.get("left_safe") is not None:
                safe = ", ".join(f"{k} ({v})" for k, v in stopped["left_safe"].items())
                progress.stage(f"companion stopped; left in a safe state: {safe or 'none'}")
        progress.close()
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, previous)
        if proxy is not None:
            proxy.close()
        if sim.poll() is None:
            sim.send_signal(signal.SIGTERM)
        try:
            sim_cpu = _cpu_s(sim)
        except ChildProcessError:
            sim_cpu = 0.0
    truth = [json.loads(line) for line in (logs / "ground_truth.jsonl").open()] \
        if (logs / "ground_truth.jsonl").exists() else []
    from simulator.mavlink.conformance import summarise

    # what the companion sent that the real firmware would refuse or ignore (the simulator
    # appends every entry to conformance.jsonl as it happens)
    entries = [json.loads(line) for line in (logs / "conformance.jsonl").open()] \
        if (logs / "conformance.jsonl").exists() else []
    summary.update({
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
    })
    if proxy is not None:
        summary["link"] = dict(proxy.stats)
    return summary

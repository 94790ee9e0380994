"""The supervisor of `nbc run` (ROS-free, standard library only): a small process beside
the runner, in its own session, that cleans up after the run even when the runner is
killed with SIGKILL.

    python -m neural_block_control.app.supervisor --runner PID --domain D

The runner writes one line "PID START" per child it starts (START: the process's start
time in clock ticks, /proc/PID/stat field 22, so a recycled pid is never touched) on the
supervisor's stdin. When that pipe closes (the runner ended, or died), the supervisor
1. waits SIGKILL_AFTER_S for the children to end on their parent-death signal, then kills
   the process group of each one still alive (its own: the runner starts each child as
   its own session);
2. removes the Fast DDS shared-memory files the run left: those of the run's processes
   (the segments they had mapped, seen every SNAPSHOT_S while they ran) and the
   shared-memory ports of the run's domain (each domain has its own port range, and a run
   holds its domain alone), each only when no live process holds its lock file (Fast DDS
   keeps a flock on `<name>_el` while the owner lives), so another process's live segment
   is never removed;
3. prints one JSON line {"killed": [pids], "removed": [file names]} and exits.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import select
import signal
import sys
import time
from pathlib import Path

from neural_block_control.app.isolation import SHM_DIR, domain_ports, lock_is_held, shm_ports

SNAPSHOT_S = 0.5
SIGKILL_AFTER_S = 0.4
#: s to wait for the killed children to be gone before their files are removed (a loaded
#: machine takes more than a second to tear down six rclpy processes; a child counts as gone
#: once it is a zombie, and by then it has closed its files, their locks with them)
REAP_WAIT_S = 10.0
#: a Fast DDS shared-memory file, by its base name (segment or port) and companion suffix
SHM_FILE = re.compile(r"^(?:sem\.)?(fastrtps_(?:port\d+|[0-9a-z]{16}))(_el|_sl|_mutex)?$")


def start_time(pid: int) -> int | None:
    """Field 22 of /proc/PID/stat (None: no such process, or a zombie)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    if fields[0] == "Z":
        return None
    return int(fields[19])


def alive(pid: int, started: int) -> bool:
    return start_time(pid) == started


def mapped_segments(pid: int, shm_dir: Path = SHM_DIR) -> set[str]:
    """Base names of the Fast DDS shared-memory files a process has mapped."""
    prefix = f"{shm_dir}/"
    out: set[str] = set()
    try:
        lines = Path(f"/proc/{pid}/maps").read_text().splitlines()
    except OSError:
        return out
    for line in lines:
        path = line.rsplit(None, 1)[-1] if "/" in line else ""
        if path.startswith(prefix):
            match = SHM_FILE.match(path[len(prefix):])
            if match:
                out.add(match.group(1))
    return out


def companions(base: str) -> list[str]:
    return [base, f"{base}_el", f"{base}_sl", f"sem.{base}_mutex"]


def clean(bases: set[str], domain: int | None, shm_dir: Path = SHM_DIR) -> list[str]:
    """Remove the files of each base name (and of the domain's shared-memory ports) whose
    lock no live process holds; returns the names removed."""
    candidates = set(bases)
    if domain is not None:
        ports = domain_ports(domain)
        candidates.update(path.name for port, path in shm_ports(shm_dir).items() if port in ports)
    removed = []
    for base in sorted(candidates):
        if lock_is_held(shm_dir / f"{base}_el") or lock_is_held(shm_dir / f"{base}_sl"):
            continue  # a live process owns it
        for name in companions(base):
            try:
                (shm_dir / name).unlink()
                removed.append(name)
            except FileNotFoundError:
                pass
            except OSError:
                pass
    return removed


def supervise(runner: int, domain: int | None, stream=None, shm_dir: Path = SHM_DIR) -> dict[str, list]:
    """Follow the children announced on stream until it closes, then clean up (module text)."""
    stream = stream if stream is not None else sys.stdin.buffer
    fd = stream.fileno()
    children: dict[int, int] = {}
    seen: set[str] = set()
    buffer = b""
    while True:
        ready, _, _ = select.select([fd], [], [], SNAPSHOT_S)
        if ready:
            chunk = os.read(fd, 4096)
            if not chunk:
                break
            buffer += chunk
            *lines, buffer = buffer.split(b"\n")
            for line in lines:
                parts = line.split()
                if len(parts) == 2:
                    children[int(parts[0])] = int(parts[1])
        for pid in (runner, *children):
            seen |= mapped_segments(pid, shm_dir)
    deadline = time.monotonic() + SIGKILL_AFTER_S
    while any(alive(p, s) for p, s in children.items()) and time.monotonic() < deadline:
        time.sleep(0.02)
    killed = []
    for pid, started in children.items():
        if alive(pid, started):
            try:
                os.killpg(pid, signal.SIGKILL)  # its own group (start_new_session)
                killed.append(pid)
            except (ProcessLookupError, PermissionError):
                pass
    deadline = time.monotonic() + REAP_WAIT_S
    while any(alive(p, s) for p, s in children.items()) and time.monotonic() < deadline:
        time.sleep(0.02)
    return {"killed": killed, "removed": clean(seen, domain, shm_dir)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runner", type=int, required=True, help="pid of the runner")
    parser.add_argument("--domain", type=int, default=None, help="the run's ROS domain ID")
    args = parser.parse_args(argv)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the runner's Ctrl-C is not ours
    result = supervise(args.runner, args.domain)
    try:
        print(json.dumps(result), flush=True)
    except OSError:  # the runner is gone: nobody reads
        pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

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
   (the segments they had mapped: a process's maps are read every SNAPSHOT_S for its first
   SETTLED_AFTER_S, when its participant makes its segments, and for RESCAN_S after every
   change of the shared-memory directory's names, whenever it comes; otherwise every
   SETTLED_SNAPSHOT_S, and once more when the pipe closes), the segments made while the
   run ran (a fallback for one made and left between two reads) and the shared-memory ports
   of the run's domain (each domain has its own port range, and a run holds its domain
   alone), each only when no live process holds its lock file (Fast DDS
   keeps a flock on `<name>_el` while the owner lives), so another process's live segment
   is never removed;
3. prints one JSON line {"killed": [pids], "removed": [file names], "left": [segments in use],
   "known": count, "unseen": [segments only the fallback found]} and exits; the same as a
   sentence on stderr, which the runner sends to OUT/logs/supervisor.log (the record when
   the runner was killed and nobody reads stdout).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import select
import signal
import sys
import time
from pathlib import Path

from neural_block_control.app.isolation import SHM_DIR, domain_ports, lock_is_held, shm_ports

SNAPSHOT_S = 0.5
#: s after which a process's segments are made (its participant's, at its start): from then on
#: its maps are read every SETTLED_SNAPSHOT_S. Reading an rclpy process's maps (1200 lines,
#: every peer's segments) costs ~6 ms; every SNAPSHOT_S for 14 processes it took 8 % of the
#: CPU of a UR5 run in lockstep, the plant's and the controllers'
SETTLED_AFTER_S = 5.0
SETTLED_SNAPSHOT_S = 5.0
#: s for which every process's maps are read each SNAPSHOT_S after the names in the shared-memory
#: directory changed: a segment made later than SETTLED_AFTER_S (a participant that started
#: late on a loaded machine, a port opened to a new peer) is seen while its maker lives
RESCAN_S = 1.5
SIGKILL_AFTER_S = 0.4
#: s to wait for the killed children to be gone before their files are removed (a loaded
#: machine takes more than a second to tear down six rclpy processes; a child counts as gone
#: once it is a zombie, and by then it has closed its files, their locks with them)
REAP_WAIT_S = 10.0
#: s before the supervisor's start from which a segment counts as made during the run (its
#: children start after it)
START_MARGIN_S = 1.0
#: s a segment file must exist before the fallback considers it (Fast DDS makes the file, then
#: takes its lock)
SETTLED_FILE_S = 0.5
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
    try:
        data = Path(f"/proc/{pid}/maps").read_bytes()
    except OSError:
        return set()
    # the path is a line's last field: only the lines that name shm_dir are parsed
    prefix = re.escape(f"{shm_dir}/".encode())
    out: set[str] = set()
    for name in re.findall(rb" " + prefix + rb"(\S+)$", data, re.MULTILINE):
        match = SHM_FILE.match(name.decode(errors="replace"))
        if match:
            out.add(match.group(1))
    return out


def _listing(shm_dir: Path) -> frozenset[str]:
    """The names in the shared-memory directory (a cheap test for new segments)."""
    try:
        return frozenset(os.listdir(shm_dir))
    except OSError:
        return frozenset()


def companions(base: str) -> list[str]:
    return [base, f"{base}_el", f"{base}_sl", f"sem.{base}_mutex"]


def made_since(since: float, shm_dir: Path = SHM_DIR) -> set[str]:
    """Base names of the Fast DDS participant segments made at or after `since` (time.time();
    the segment file's ctime) and at least SETTLED_FILE_S ago: while a run ran on its own
    domain, those of its processes, and of any other process of the host that made one
    meanwhile (a file made this instant may not have its owner's lock yet). Not ports: a port
    outlives its maker while other participants listen on it, so only the run's domain's
    ports are the run's (clean)."""
    until = time.time() - SETTLED_FILE_S
    out = set()
    for name in _listing(shm_dir):
        match = SHM_FILE.match(name)
        if match and match.group(2) is None and not match.group(1).startswith("fastrtps_port"):
            try:
                if since <= (shm_dir / name).stat().st_ctime <= until:
                    out.add(match.group(1))
            except OSError:
                pass
    return out


def orphaned(bases: set[str], domain: int | None, shm_dir: Path = SHM_DIR) -> list[str]:
    """Of each base name, and of the domain's shared-memory ports, those whose lock no live
    process holds (what a process killed with SIGKILL leaves behind)."""
    candidates = set(bases)
    if domain is not None:
        ports = domain_ports(domain)
        candidates.update(path.name for port, path in shm_ports(shm_dir).items() if port in ports)
    return [base for base in sorted(candidates)
            if not (lock_is_held(shm_dir / f"{base}_el") or lock_is_held(shm_dir / f"{base}_sl"))]


def clean_since(since: float, domain: int | None, shm_dir: Path = SHM_DIR) -> list[str]:
    """clean() of what processes started at `since` (time.time()) or later may have left: the
    segments made since (less START_MARGIN_S) and the domain's ports (the conformance kit's
    killed child, a test's processes)."""
    return clean(made_since(since - START_MARGIN_S, shm_dir), domain, shm_dir)


def clean(bases: set[str], domain: int | None, shm_dir: Path = SHM_DIR) -> list[str]:
    """Remove the files of each base name (and of the domain's shared-memory ports) whose
    lock no live process holds; returns the names removed."""
    removed = []
    for base in orphaned(bases, domain, shm_dir):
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
    started = time.time() - START_MARGIN_S
    children: dict[int, int] = {}
    announced: dict[int, float] = {runner: time.monotonic()}  # when each was first followed
    last_read: dict[int, float] = {}
    seen: set[str] = set()
    names: frozenset[str] = frozenset()
    rescan_until = -math.inf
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
                    announced.setdefault(int(parts[0]), time.monotonic())
        now = time.monotonic()
        listed = _listing(shm_dir)
        if listed != names:
            names, rescan_until = listed, now + RESCAN_S
        for pid in (runner, *children):
            settled = now - announced[pid] > SETTLED_AFTER_S and now > rescan_until
            if not settled or now - last_read.get(pid, -math.inf) >= SETTLED_SNAPSHOT_S:
                seen |= mapped_segments(pid, shm_dir)
                last_read[pid] = now
    for pid in children:  # the last look: what was made since, by those not yet gone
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
    # and what was made while the run ran, in case a process made a segment between two reads
    # of its maps and died (CI twice left a killed run's segments, which its maps had shown
    # while it ran): removed only where no live process holds its lock, as the others
    late = made_since(started, shm_dir) - seen
    removed = clean(seen | late, domain, shm_dir)
    # what it knew of and could not remove: another live process holds the lock
    left = sorted(base for base in seen | late if (shm_dir / base).exists())
    return {"killed": killed, "removed": removed, "left": left, "known": len(seen), "unseen": sorted(late)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runner", type=int, required=True, help="pid of the runner")
    parser.add_argument("--domain", type=int, default=None, help="the run's ROS domain ID")
    args = parser.parse_args(argv)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the runner's Ctrl-C is not ours
    result = supervise(args.runner, args.domain)
    # the log (stderr) is the record when the runner died and nobody reads stdout
    print(f"supervisor: killed {result['killed']}; knew {result['known']} segments, "
          f"{len(result['unseen'])} more made during the run: {' '.join(result['unseen']) or 'none'}; removed "
          f"{len(result['removed'])} files: {' '.join(result['removed'])}; left (in use) "
          f"{' '.join(result['left']) or 'none'}", file=sys.stderr, flush=True)
    try:
        print(json.dumps(result), flush=True)
    except OSError:  # the runner is gone: nobody reads
        pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

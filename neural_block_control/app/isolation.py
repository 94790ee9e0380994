"""What keeps a run over ROS to itself (ROS-free): its domain, its environment, its output
folder, and children that die with the runner.

- Domain: ROS 2 domain IDs 1-101 and 215-232 (docs/ros_interface.md, "Isolation"): Fast DDS
  maps domain d to the ports 7400 + 250 d .. + 249, which stay below Linux's ephemeral range
  (32768-60999) for d <= 101 and between it and 65535 for 215 <= d <= 232. Domain 0 is the
  default domain, where robots live: refused unless asked for (allow_zero). A domain is in
  use when a socket of this host is bound to one of its ports, a live Fast DDS
  shared-memory port of it exists, or another `nbc run` holds its lock file; a run takes
  the lock for its whole length, so two runs never share a domain.
- Environment: every variable that can route DDS off the machine (a discovery server,
  static peers, XML profiles) or move the run to another middleware is removed, unless
  kept by name (keep) or, for the discovery ones, allow_network. Every process gets the
  package's own Fast DDS profile instead (config/fastdds/loop_profile.xml: UDPv4 on
  127.0.0.1 without shared memory, a heartbeat every 0.1 s) with the discovery range
  SYSTEM_DEFAULT, so that rmw_fastrtps applies the profile's transport as it is. Where the
  discovery range is the environment's (kept by name, or allow_network), the profile is
  network_profile.xml (the same without the transport) with Fast DDS's built-in UDPv4 alone
  (FASTDDS_BUILTIN_TRANSPORTS, unless the environment sets it; under a LOCALHOST range
  rmw_fastrtps adds shared memory anyway); where one's own profile variable is kept, that
  profile with the LOCALHOST range.
- Output folder: created and proven writable before anything starts; each failure is one
  line (OutputError).
- Children: started through a tiny exec wrapper that sets the parent-death signal
  (prctl PR_SET_PDEATHSIG) and checks the parent is still there, so a runner killed with
  SIGKILL takes its nodes with it (app/supervisor.py cleans up after them).
"""
from __future__ import annotations

import errno
import fcntl
import os
import re
import signal
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Iterable, Mapping

from neural_block_control.nodes.transport import BUILTIN_VARIABLE, PROFILE_VARIABLE, RANGE_VARIABLE

#: ROS 2 domain IDs usable with Fast DDS on Linux (module text)
VALID_DOMAINS = (*range(0, 102), *range(215, 233))
PORT_BASE, DOMAIN_GAIN, PORTS_PER_DOMAIN = 7400, 250, 250
SHM_DIR = Path("/dev/shm")
LOCK_DIR = Path(tempfile.gettempdir()) / "neural_block_control-domains"

#: removed from the run's environment (module text); the discovery ones are kept with
#: allow_network, any of them by name with keep
DISCOVERY_VARIABLES = ("ROS_DISCOVERY_SERVER", "ROS_SUPER_CLIENT", "ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY",
                       RANGE_VARIABLE)
#: the XML profile variables (Fast DDS 2.14 reads the FASTRTPS_ one)
PROFILE_VARIABLES = (PROFILE_VARIABLE, "FASTDDS_DEFAULT_PROFILES_FILE")
MIDDLEWARE_VARIABLES = (*PROFILE_VARIABLES, "FASTDDS_ENVIRONMENT_FILE", "SKIP_DEFAULT_XML_FILE",
                        "RMW_FASTRTPS_USE_QOS_FROM_XML", "FASTDDS_STATISTICS", "RMW_IMPLEMENTATION",
                        "RCL_ASSERT_RMW_ID_MATCHES")
#: other middlewares' configuration (Cyclone DDS, Zenoh, Connext, GurumDDS, OpenDDS)
MIDDLEWARE_PREFIXES = ("CYCLONEDDS_", "ZENOH_", "RMW_ZENOH_", "NDDS_", "CONNEXTDDS_", "GURUMDDS_", "OPENDDS_")
#: what every process of a run gets: no XML profile from the working directory (OUT),
#: unbuffered output, no colours in the logs (the discovery range and the profile: module text)
RUN_VARIABLES = {"SKIP_DEFAULT_XML_FILE": "1", "PYTHONUNBUFFERED": "1", "RCUTILS_COLORIZED_OUTPUT": "0"}
#: the package's profiles, in config/
LOOP_PROFILE = Path("fastdds") / "loop_profile.xml"
NETWORK_PROFILE = Path("fastdds") / "network_profile.xml"


def loop_profile() -> Path:
    """The package's Fast DDS profile of a run on this host (config/fastdds/loop_profile.xml:
    why, in the file)."""
    from neural_block_control.params.files import config_dir

    return config_dir() / LOOP_PROFILE


def network_profile() -> Path:
    """loop_profile() without its localhost transport, for a run across hosts."""
    from neural_block_control.params.files import config_dir

    return config_dir() / NETWORK_PROFILE


class OutputError(ValueError):
    """The output folder cannot be used (one line: what and why)."""


# ------------------------------------------------------------------------------ domain
def domain_ports(domain: int) -> range:
    """The UDP/TCP ports Fast DDS's port mapping gives domain d (every participant)."""
    start = PORT_BASE + DOMAIN_GAIN * domain
    return range(start, start + PORTS_PER_DOMAIN)


def check_domain(domain: int, allow_zero: bool = False) -> None:
    """ValueError for a domain ID a run may not use (module text)."""
    if domain == 0 and not allow_zero:
        raise ValueError("--domain-id 0 is the default ROS domain, where robots and other ROS users live: "
                         "choose 1-101 or 215-232, or pass --allow-domain-0")
    if domain not in VALID_DOMAINS:
        raise ValueError(f"--domain-id {domain}: must be 1-101 or 215-232 (ROS 2 domain IDs whose Fast DDS "
                         "ports fit this host's port ranges)")


def _bound_ports() -> set[int]:
    """Local ports of every UDP and TCP socket of this host's network namespace."""
    ports: set[int] = set()
    for name in ("udp", "udp6", "tcp", "tcp6"):
        try:
            lines = Path(f"/proc/net/{name}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) > 1 and ":" in fields[1]:
                ports.add(int(fields[1].rsplit(":", 1)[1], 16))
    return ports


def lock_is_held(path: Path) -> bool:
    """Whether a live process holds a flock on path (Fast DDS's shared-memory lock files,
    this module's domain locks); False when the file is gone."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)  # closing releases a lock taken here
    return False


SHM_PORT = re.compile(r"^fastrtps_port(\d+)$")


def shm_ports(shm_dir: Path = SHM_DIR) -> dict[int, Path]:
    """Fast DDS shared-memory ports on this host: port -> its segment file."""
    try:
        names = os.listdir(shm_dir)
    except OSError:
        return {}
    return {int(m.group(1)): shm_dir / name for name in names if (m := SHM_PORT.match(name))}


def domain_in_use(domain: int, shm_dir: Path = SHM_DIR, *, count_locks: bool = True) -> str:
    """Why domain d is in use on this host ('' when it is free): a bound port of its
    range, a live shared-memory port of it, or (count_locks) another run's lock."""
    ports = domain_ports(domain)
    bound = sorted(p for p in _bound_ports() if p in ports)
    if bound:
        return f"a process of this host has port {bound[0]} of its port range bound (a DDS participant)"
    live = sorted(p for p, path in shm_ports(shm_dir).items()
                  if p in ports and lock_is_held(Path(f"{path}_el")))
    if live:
        return f"a DDS participant of this host has its shared-memory port {live[0]} open"
    if count_locks and lock_is_held(LOCK_DIR / f"{domain}.lock"):
        return "another nbc run holds it"
    return ""


@dataclass
class DomainClaim:
    """A domain held by this run (its lock file, open and locked, until release)."""

    domain: int
    handle: IO[bytes] | None

    def release(self) -> None:
        if self.handle is not None:
            self.handle.close()
            self.handle = None


def _lock(domain: int) -> IO[bytes] | None:
    LOCK_DIR.mkdir(parents=True, exist_ok=True)
    handle = open(LOCK_DIR / f"{domain}.lock", "ab")
    try:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        return None
    return handle


def claim_domain(domain: int | None, *, allow_zero: bool = False, seed: int | None = None) -> DomainClaim:
    """The run's domain, locked: the given one (ValueError when invalid or in use), else a
    free one of 1..101 derived from the pid."""
    if domain is not None:
        check_domain(domain, allow_zero)
        why = domain_in_use(domain)
        handle = None if why else _lock(domain)
        if handle is None:
            raise ValueError(f"--domain-id {domain}: the domain is in use on this host "
                             f"({why or 'another nbc run holds it'}); choose another or leave --domain-id out")
        return DomainClaim(domain, handle)
    for candidate in free_domains(seed):
        handle = _lock(candidate)
        if handle is not None:
            if not domain_in_use(candidate, count_locks=False):  # taken meanwhile by another program
                return DomainClaim(candidate, handle)
            handle.close()
    raise ValueError("no free ROS domain ID in 1..101 on this host")


def free_domains(seed: int | None = None) -> Iterable[int]:
    """Domains of 1..101 free on this host, in an order derived from the pid (or seed)."""
    start = (os.getpid() if seed is None else seed) % 101
    for offset in range(101):
        domain = 1 + (start + offset) % 101
        if not domain_in_use(domain):
            yield domain


def free_domain_id(seed: int | None = None) -> int:
    """A domain ID of 1..101 free on this host (not claimed: see claim_domain)."""
    for domain in free_domains(seed):
        return domain
    raise ValueError("no free ROS domain ID in 1..101 on this host")


# ------------------------------------------------------------------------------ environment
def scrubbed(name: str, keep: Iterable[str] = (), allow_network: bool = False) -> bool:
    """Whether the run removes this variable from its environment."""
    if name in set(keep) or (allow_network and name in DISCOVERY_VARIABLES):
        return False
    return name in DISCOVERY_VARIABLES or name in MIDDLEWARE_VARIABLES or name.startswith(MIDDLEWARE_PREFIXES)


def isolated_env(domain: int, base: Mapping[str, str] | None = None, *, keep: Iterable[str] = (),
                 allow_network: bool = False) -> tuple[dict[str, str], list[str]]:
    """The environment of every process of a run, and the names it removed (module text)."""
    keep = list(keep)
    source = dict(os.environ if base is None else base)
    ours = {k: v for k, v in RUN_VARIABLES.items() if k not in keep}
    own_range = allow_network or RANGE_VARIABLE in keep
    profile = network_profile() if own_range else loop_profile()
    if any(k in keep and k in source for k in PROFILE_VARIABLES) or not profile.is_file():   # one's own wins
        profile = None
    if profile is not None:
        ours[PROFILE_VARIABLES[0]] = str(profile)
        if own_range and BUILTIN_VARIABLE not in source:   # network_profile.xml keeps Fast DDS's built-in
            ours[BUILTIN_VARIABLE] = "UDPv4"                # transports: without shared memory
    if not own_range:
        ours[RANGE_VARIABLE] = "SYSTEM_DEFAULT" if profile is not None else "LOCALHOST"
    env = {k: v for k, v in source.items() if not scrubbed(k, keep, allow_network)}
    env.update(ours)
    env["ROS_DOMAIN_ID"] = str(domain)
    # a LOCALHOST range is replaced by the profile's own localhost transport, not removed
    removed = sorted(k for k in source if scrubbed(k, keep, allow_network) and source[k] != ours.get(k)
                     and not (k == RANGE_VARIABLE and source[k] == "LOCALHOST"))
    return env, removed


# ------------------------------------------------------------------------------ output
def describe(error: OSError) -> str:
    """One line for an OSError: what could not be done, and why."""
    what = f"{error.filename}: " if error.filename else ""
    reason = {errno.ENOSPC: "no space left on the device", errno.EROFS: "read-only file system",
              errno.EACCES: "permission denied", errno.EDQUOT: "disk quota exceeded",
              errno.EFBIG: "file too large for this file system or limit",
              errno.ENOTDIR: "a part of the path is a file, not a folder"}.get(error.errno or 0,
                                                                             error.strerror or str(error))
    return f"{what}{reason}"


#: written and removed again to prove OUT takes data (a nearly full disk fails here)
PROBE_BYTES = 256 * 1024


def prepare_out(out: Path) -> None:
    """Create OUT (and its parents) and prove it takes PROBE_BYTES; OutputError otherwise."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: is a file, not a folder")
    probe = out / ".nbc-write-probe"
    try:
        out.mkdir(parents=True, exist_ok=True)
        with open(probe, "wb") as handle:
            handle.write(b"\0" * PROBE_BYTES)
            handle.flush()
            os.fsync(handle.fileno())
    except OSError as error:
        raise OutputError(f"--out {out}: cannot write there: {describe(error)}") from None
    finally:
        try:
            probe.unlink()
        except OSError:
            pass


# ------------------------------------------------------------------------------ children
#: the exec wrapper of every child: parent-death signal, parent check (the runner may have
#: died before prctl), then exec the node; `-S`: no site import, a few ms
_PDEATHSIG = ("import ctypes,os,sys\n"
              "if ctypes.CDLL(None,use_errno=True).prctl(1,int(sys.argv[1]),0,0,0)!=0:os._exit(126)\n"
              "if os.getppid()!=int(sys.argv[2]):os._exit(125)\n"
              "os.execvp(sys.argv[3],sys.argv[3:])\n")
#: what a child gets when the runner dies: a clean stop (the recorder closes its bag); the
#: supervisor sends SIGKILL to whoever is still there shortly after
PARENT_DEATH_SIGNAL = signal.SIGTERM


def with_parent_death_signal(command: list[str], sig: int = PARENT_DEATH_SIGNAL) -> list[str]:
    """command, exec'd through the parent-death wrapper (PR_SET_PDEATHSIG = 1)."""
    return [sys.executable, "-S", "-c", _PDEATHSIG, str(int(sig)), str(os.getpid()), *command]

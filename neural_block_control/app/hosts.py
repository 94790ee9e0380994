"""`nbc run --hosts`: every joint's controller on a host of its own (docs/hardware_bridge.md,
"Several hosts"), the paper's decentralization made literal with Linux network namespaces.

    hub      a namespace holding the bridge device br0 (the "switch")
    control  nbc itself (its monitor) and the recorder
    plant    the bridge (plant_sim, or udp_bridge with its drive, or the ros2_control
             adapter with its stand-in) and the reference generators
    <joint>  that joint's controller, one namespace each

each joined to br0 by a veth pair, 10.231.0.0/24, multicast routed on the link. DDS runs over
UDPv4 only (shared memory would bypass the link) with ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET:
multicast discovery across the link, which stays inside the run's namespaces. nbc enters the
control namespace for the run (setns on its main thread, before any DDS thread exists) and
leaves it before the namespaces are deleted, always, also when the run fails (atexit too).
Needs CAP_SYS_ADMIN and `ip` (iproute2); `available()` says why not where it is missing.
"""
from __future__ import annotations

import atexit
import ctypes
import os
import shutil
import subprocess
from typing import Sequence

from neural_block_control.app.isolation import (BUILTIN_VARIABLE, PROFILE_VARIABLES, RANGE_VARIABLE, loop_profile,
                                                 network_profile)
from neural_block_control.app.launch_file import ProcessSpec

CLONE_NEWNET = 0x40000000
SUBNET = "10.231.0"
CONTROL, PLANT = "control", "plant"
#: the processes that stay on the plant's host with it (a drive, a stand-in, references)
PLANT_SIDE = ("plant_sim", "drive_emulator", "controller_manager")


class HostsError(RuntimeError):
    """The namespaces could not be set up."""


def _ip(*args: str) -> None:
    result = subprocess.run(["ip", *args], capture_output=True, text=True)
    if result.returncode != 0:
        raise HostsError(f"ip {' '.join(args)}: {result.stderr.strip()}")


def available() -> tuple[bool, str]:
    """Whether network namespaces can be made here, and why not."""
    if shutil.which("ip") is None:
        return False, "no `ip` command (iproute2)"
    name = f"nbcprobe{os.getpid()}"
    try:
        _ip("netns", "add", name)
    except HostsError as error:
        return False, f"network namespaces are not permitted here ({error})"
    try:
        _ip("netns", "del", name)
    except HostsError:
        pass
    return True, ""


def host_of(spec: ProcessSpec) -> str:
    """Where a process of the run goes: a joint's controller on its joint's host."""
    if spec.name.endswith("_controller") and spec.name != "computed_torque_controller":
        return spec.name[: -len("_controller")]
    if spec.name == "recorder":
        return CONTROL
    return PLANT


class Hosts:
    """The run's namespaces; start() makes them, close() removes them (idempotent)."""

    def __init__(self, hosts: Sequence[str], tag: str | None = None) -> None:
        self.tag = tag or f"nbc{os.getpid()}"
        self.hosts = [CONTROL, *[h for h in dict.fromkeys(hosts) if h != CONTROL]]
        self.hub = f"{self.tag}-hub"
        self.made: list[str] = []
        self._home: int | None = None
        self.addresses: dict[str, str] = {}

    def namespace(self, host: str) -> str:
        return f"{self.tag}-{host}"

    def start(self) -> None:
        try:
            _ip("netns", "add", self.hub)
            self.made.append(self.hub)
            atexit.register(self.close)
            _ip("-n", self.hub, "link", "add", "br0", "type", "bridge")
            _ip("-n", self.hub, "link", "set", "br0", "up")
            for i, host in enumerate(self.hosts):
                ns = self.namespace(host)
                _ip("netns", "add", ns)
                self.made.append(ns)
                veth = f"v{i}"
                _ip("-n", self.hub, "link", "add", veth, "type", "veth", "peer", "name", "eth0", "netns", ns)
                _ip("-n", self.hub, "link", "set", veth, "master", "br0", "up")
                address = f"{SUBNET}.{10 + i}"
                _ip("-n", ns, "addr", "add", f"{address}/24", "dev", "eth0")
                _ip("-n", ns, "link", "set", "eth0", "up", "multicast", "on")
                _ip("-n", ns, "link", "set", "lo", "up")
                _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", "eth0")
                self.addresses[host] = address
        except HostsError:
            self.close()
            raise

    def prefix(self, host: str) -> list[str]:
        return ["ip", "netns", "exec", self.namespace(host)]

    def place(self, specs: Sequence[ProcessSpec]) -> dict[str, str]:
        """Prefix every process (but those of the control host, nbc's own) with its host."""
        placed = {}
        for spec in specs:
            host = host_of(spec)
            placed[spec.name] = host
            if host != CONTROL:
                spec.prefix = [*self.prefix(host), *spec.prefix]
        return placed

    @staticmethod
    def environment(env: dict[str, str]) -> dict[str, str]:
        """DDS across the link: UDPv4 only, multicast discovery on the run's subnet (the
        package's profile without its localhost transport)."""
        env = dict(env)
        env.update({RANGE_VARIABLE: "SUBNET", BUILTIN_VARIABLE: "UDPv4"})
        if env.get(PROFILE_VARIABLES[0]) == str(loop_profile()):
            env[PROFILE_VARIABLES[0]] = str(network_profile())
        env.pop("ROS_STATIC_PEERS", None)
        return env

    def enter_control(self) -> None:
        """Move this thread (nbc's main thread, before rclpy starts) into the control host."""
        libc = ctypes.CDLL(None, use_errno=True)
        self._home = os.open("/proc/self/ns/net", os.O_RDONLY)
        fd = os.open(f"/run/netns/{self.namespace(CONTROL)}", os.O_RDONLY)
        try:
            if libc.setns(fd, CLONE_NEWNET) != 0:
                raise HostsError(f"setns into {self.namespace(CONTROL)}: {os.strerror(ctypes.get_errno())}")
        finally:
            os.close(fd)

    def close(self) -> None:
        if self._home is not None:
            ctypes.CDLL(None, use_errno=True).setns(self._home, CLONE_NEWNET)
            os.close(self._home)
            self._home = None
        for ns in reversed(self.made):   # a namespace's veth ends go with it
            try:
                _ip("netns", "del", ns)
            except HostsError:
                pass
        self.made.clear()

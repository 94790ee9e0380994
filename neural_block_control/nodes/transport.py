"""Whether this process's DDS participant has Fast DDS's shared-memory transport, read from
its environment and profile as rmw_fastrtps and Fast DDS 2.14 read them (ROS-free).

A bridge says so when it starts: with shared memory a participant killed beside the bridge
(a controller that crashes) leaves its ports behind, and the bridge's loop, whose thread
publishes the states, waited on one for up to two seconds, its safety layer idle meanwhile
(docs/hardware_bridge.md, "A participant killed beside a running loop"). It also says when
the host cuts the socket buffers its profile asks for (Linux does so silently).
"""
from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Mapping

#: FASTDDS_BUILTIN_TRANSPORTS values whose transports include shared memory (DEFAULT when unset)
SHARED_MEMORY_BUILTINS = frozenset({"DEFAULT", "DEFAULTv6", "SHM", "LARGE_DATA", "LARGE_DATAv6"})
#: the profile variable Fast DDS 2.14 reads, and the file it loads from the working directory without it
PROFILE_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"
#: rmw's discovery range (LOCALHOST adds shared memory to the participant's transports)
RANGE_VARIABLE = "ROS_AUTOMATIC_DISCOVERY_RANGE"
#: the built-in transports Fast DDS gives a participant whose profile keeps them
BUILTIN_VARIABLE = "FASTDDS_BUILTIN_TRANSPORTS"
DEFAULT_PROFILE_FILE = "DEFAULT_FASTRTPS_PROFILES.xml"
#: a transport descriptor's buffer fields and the Linux limit (/proc/sys/net/core/) that caps each
BUFFER_LIMITS = {"receiveBufferSize": "rmem_max", "sendBufferSize": "wmem_max"}
ADVICE = ("run it with config/fastdds/loop_profile.xml and ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT on one "
          "host, or FASTDDS_BUILTIN_TRANSPORTS=UDPv4 across hosts (docs/hardware_bridge.md, \"A participant "
          "killed beside a running loop\")")


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def user_transports(path: Path) -> tuple[bool, list[dict[str, str]]] | None:
    """(whether the default participant profile keeps the built-in transports, the fields of
    each of its user transports' descriptors), or None for a file that cannot be read as a
    profile."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError):
        return None
    descriptors = {}
    for descriptor in root.iter():
        if _local(descriptor.tag) == "transport_descriptor":
            fields = {_local(child.tag): (child.text or "").strip() for child in descriptor}
            descriptors[fields.get("transport_id", "")] = fields
    participant = next((e for e in root.iter() if _local(e.tag) == "participant"
                        and e.get("is_default_profile", "").lower() == "true"), None)
    if participant is None:
        return True, []
    builtin, user = True, []
    for element in participant.iter():
        name = _local(element.tag)
        if name == "useBuiltinTransports":
            builtin = (element.text or "").strip().lower() != "false"
        elif name == "userTransports":
            user += [descriptors.get((child.text or "").strip(), {}) for child in element
                     if _local(child.tag) == "transport_id"]
    return builtin, user


def profile_transports(path: Path) -> tuple[bool, list[str]] | None:
    """(whether the default participant profile keeps the built-in transports, the types of
    its user transports), or None for a file that cannot be read as a profile."""
    transports = user_transports(path)
    if transports is None:
        return None
    builtin, user = transports
    return builtin, [fields.get("type", "") for fields in user]


def profile_path(env: Mapping[str, str], cwd: Path | None = None) -> str | None:
    """The profile file Fast DDS 2.14 loads for a participant started with `env` in `cwd`."""
    profile = env.get(PROFILE_VARIABLE)
    if not profile and env.get("SKIP_DEFAULT_XML_FILE") != "1":
        candidate = (Path.cwd() if cwd is None else cwd) / DEFAULT_PROFILE_FILE
        profile = str(candidate) if candidate.is_file() else None
    return profile or None


def shared_memory(env: Mapping[str, str] | None = None, cwd: Path | None = None) -> str:
    """Why a participant started with `env` (this process's environment by default) has
    Fast DDS's shared-memory transport; "" when it has none, or a profile cannot be read."""
    env = os.environ if env is None else env
    if env.get("ROS_LOCALHOST_ONLY") == "1":
        return "ROS_LOCALHOST_ONLY=1 (rmw_fastrtps adds shared memory to localhost-only discovery)"
    if env.get(RANGE_VARIABLE) == "LOCALHOST":
        return "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (rmw_fastrtps adds shared memory to it)"
    profile = profile_path(env, cwd)
    builtin = True
    if profile:
        transports = profile_transports(Path(profile))
        if transports is None:
            return ""
        builtin, user = transports
        if "SHM" in user:
            return f"the profile {profile} has a shared-memory transport"
    kinds = env.get(BUILTIN_VARIABLE, "") or "DEFAULT"
    if builtin and kinds.split("?", 1)[0] in SHARED_MEMORY_BUILTINS:
        return f"Fast DDS's built-in transports ({kinds}) include shared memory"
    return ""


def host_buffer_limits() -> dict[str, int]:
    """This host's caps on a socket's buffers, per profile field (bytes): Linux cuts a larger
    request to them without a word (net.core.rmem_max, wmem_max); {} where they cannot be read."""
    limits = {}
    for field, name in BUFFER_LIMITS.items():
        try:
            limits[field] = int(Path(f"/proc/sys/net/core/{name}").read_text())
        except (OSError, ValueError):
            pass
    return limits


def capped_buffers(env: Mapping[str, str] | None = None, cwd: Path | None = None,
                   limits: Mapping[str, int] | None = None) -> str:
    """What the host cuts from the socket buffers the participant's profile asks for, and how
    to raise the caps; "" when nothing is cut (or no profile asks for a size)."""
    env = os.environ if env is None else env
    limits = host_buffer_limits() if limits is None else limits
    profile = profile_path(env, cwd)
    transports = user_transports(Path(profile)) if profile else None
    if transports is None:
        return ""
    cut, raise_ = [], []
    for field, name in BUFFER_LIMITS.items():
        asked = max((int(f[field]) for f in transports[1] if f.get(field, "").isdigit()), default=0)
        if field in limits and asked > limits[field]:
            cut.append(f"{field} {asked} > net.core.{name} {limits[field]}")
            raise_.append(f"net.core.{name}={asked}")
    if not cut:
        return ""
    return (f"{'; '.join(cut)} (bytes): a reader stalled for tens of milliseconds loses datagrams, reliable "
            f"samples among them; raise the caps: sysctl -w {' '.join(raise_)}")

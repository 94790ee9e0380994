"""nodes/transport.py: whether a participant has Fast DDS's shared-memory transport, from its
environment and profile (the bridge's warning at start), and that every environment `nbc run`
gives its processes has none."""
from __future__ import annotations

from pathlib import Path

import pytest

from neural_block_control.app import isolation
from neural_block_control.app.hosts import Hosts
from neural_block_control.nodes.transport import capped_buffers, host_buffer_limits, profile_transports, shared_memory

SHM_PROFILE = """<?xml version="1.0"?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor><transport_id>shm</transport_id><type>SHM</type></transport_descriptor>
    <transport_descriptor><transport_id>udp</transport_id><type>UDPv4</type></transport_descriptor>
  </transport_descriptors>
  <participant profile_name="p" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>udp</transport_id><transport_id>shm</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""
LOOP = str(isolation.loop_profile())
NETWORK = str(isolation.network_profile())

CASES = [
    # (environment, the reason's words, or "" for none)
    ({}, "built-in transports (DEFAULT)"),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}, "LOCALHOST"),
    ({"ROS_LOCALHOST_ONLY": "1"}, "ROS_LOCALHOST_ONLY=1"),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}, ""),
    ({"FASTDDS_BUILTIN_TRANSPORTS": "LARGE_DATA?max_msg_size=1MB"}, "LARGE_DATA"),
    ({"FASTDDS_BUILTIN_TRANSPORTS": "SHM"}, "(SHM)"),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT", "FASTRTPS_DEFAULT_PROFILES_FILE": LOOP}, ""),
    # the loop profile under rmw's localhost range: rmw adds shared memory to its transport
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "FASTRTPS_DEFAULT_PROFILES_FILE": LOOP}, "LOCALHOST"),
    ({"FASTRTPS_DEFAULT_PROFILES_FILE": NETWORK}, "built-in transports"),
    ({"FASTRTPS_DEFAULT_PROFILES_FILE": NETWORK, "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}, ""),
    ({"FASTRTPS_DEFAULT_PROFILES_FILE": "/nowhere.xml"}, ""),   # cannot tell: not said
]


@pytest.mark.parametrize("env,words", CASES)
def test_shared_memory_is_found_where_rmw_and_fast_dds_add_it(env, words, tmp_path):
    why = shared_memory({"SKIP_DEFAULT_XML_FILE": "1", **env}, cwd=tmp_path)
    assert (words in why) if words else why == "", why


def test_a_profile_with_a_shared_memory_transport_is_named(tmp_path):
    profile = tmp_path / "shm.xml"
    profile.write_text(SHM_PROFILE)
    assert profile_transports(profile) == (False, ["UDPv4", "SHM"])
    assert "shm.xml has a shared-memory transport" in shared_memory(
        {"FASTRTPS_DEFAULT_PROFILES_FILE": str(profile), "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"})
    assert profile_transports(Path(LOOP)) == (False, ["UDPv4"])


def test_the_working_directorys_default_profile_counts_unless_skipped(tmp_path):
    """Fast DDS loads DEFAULT_FASTRTPS_PROFILES.xml from the working directory when no profile
    variable names one, unless SKIP_DEFAULT_XML_FILE=1."""
    (tmp_path / "DEFAULT_FASTRTPS_PROFILES.xml").write_text(Path(LOOP).read_text())
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT"}
    assert shared_memory(env, cwd=tmp_path) == ""
    assert "built-in" in shared_memory({**env, "SKIP_DEFAULT_XML_FILE": "1"}, cwd=tmp_path)


def test_every_environment_nbc_run_gives_has_no_shared_memory(tmp_path):
    env, _ = isolation.isolated_env(5, {"PATH": "/bin", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    assert shared_memory(env, cwd=tmp_path) == ""
    across, _ = isolation.isolated_env(5, {"PATH": "/bin"}, allow_network=True)
    assert shared_memory(across, cwd=tmp_path) == ""                      # nbc run --allow-network
    assert shared_memory(Hosts.environment(across), cwd=tmp_path) == ""   # nbc run --hosts


def test_one_s_own_built_in_transports_are_kept_and_a_localhost_range_still_has_shared_memory(tmp_path):
    """--allow-network keeps the shell's FASTDDS_BUILTIN_TRANSPORTS when it has one (the bridge
    then says so), and the shell's LOCALHOST range gets shared memory from rmw_fastrtps whatever
    the built-in transports are (measured: a participant under LOCALHOST with UDPv4 maps its
    segments)."""
    own, _ = isolation.isolated_env(5, {"PATH": "/bin", "FASTDDS_BUILTIN_TRANSPORTS": "SHM"}, allow_network=True)
    assert own["FASTDDS_BUILTIN_TRANSPORTS"] == "SHM"
    assert "built-in transports (SHM)" in shared_memory(own, cwd=tmp_path)
    local, _ = isolation.isolated_env(5, {"PATH": "/bin", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"},
                                      allow_network=True)
    assert local["FASTDDS_BUILTIN_TRANSPORTS"] == "UDPv4"
    assert "LOCALHOST" in shared_memory(local, cwd=tmp_path)


def test_socket_buffers_the_host_cuts_are_named_with_the_sysctl_that_raises_them(tmp_path):
    """Linux cuts a socket buffer larger than net.core.rmem_max / wmem_max without a word (a
    participant asking 4 MiB under 208 KiB caps got 208 KiB and started): the bridge says what
    is cut, by field, and the sysctl that gives the profile its size."""
    env = {"FASTRTPS_DEFAULT_PROFILES_FILE": LOOP}
    said = capped_buffers(env, limits={"receiveBufferSize": 212992, "sendBufferSize": 212992})
    assert said.startswith("receiveBufferSize 4194304 > net.core.rmem_max 212992; "
                           "sendBufferSize 4194304 > net.core.wmem_max 212992 (bytes)"), said
    assert said.endswith("sysctl -w net.core.rmem_max=4194304 net.core.wmem_max=4194304"), said
    only = capped_buffers(env, limits={"receiveBufferSize": 212992, "sendBufferSize": 4194304})
    assert "rmem_max" in only and "wmem_max" not in only
    assert capped_buffers(env, limits={"receiveBufferSize": 4194304, "sendBufferSize": 4194304}) == ""
    assert capped_buffers(env, limits={}) == ""   # caps that cannot be read: nothing judged
    network = {"FASTRTPS_DEFAULT_PROFILES_FILE": str(Path(LOOP).with_name("network_profile.xml"))}
    assert capped_buffers(network, limits={"receiveBufferSize": 1, "sendBufferSize": 1}) == ""   # no sizes asked
    assert set(host_buffer_limits()) == {"receiveBufferSize", "sendBufferSize"}
    assert all(v > 0 for v in host_buffer_limits().values())

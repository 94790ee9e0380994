<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The Fast DDS profile every process of `nbc run` gets (FASTRTPS_DEFAULT_PROFILES_FILE, the
  name Fast DDS 2.14 reads, with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT so that
  rmw_fastrtps applies it as it is; docs/ros_interface.md, "QoS"). `nbc run` told to keep
  either profile variable (its option keep-env) keeps one's own instead. network_profile.xml
  is this profile without its transport, for runs across hosts (`nbc run`'s options hosts
  and allow-network).

  Transport: UDPv4 on 127.0.0.1 only, no shared memory; discovery by unicast to 127.0.0.1
  (32 participants' ports), as rmw_fastrtps's LOCALHOST range does, which adds Fast DDS's
  shared-memory transport to it. With shared memory a participant killed with SIGKILL (a
  controller that crashes) leaves its ports behind, and a writer sending to one of them waits
  on it: the bridge's loop, whose thread publishes the states, stopped 1.02 s after such a
  kill (tools/kill_stall.py: one in 54 kills here; 0 in 60 with this transport), and a
  participant joining the run stalled the loop 57-134 ms (0 in 60 joins with it). While the
  loop waits, its safety layer does not run (docs/hardware_bridge.md, "A participant killed
  beside a running loop"). The sockets' buffers are 4 MiB (the system's 208 KiB by default;
  Linux caps them at net.core.rmem_max and wmem_max): a reader stalled for 40 ms on a loaded
  host overflowed 208 KiB of datagrams at the 4,400 messages a second a run publishes, and
  the recorder lost a sample on four topics of a reliable run (a reliable writer's history
  of 10 samples had moved on by its next heartbeat); shared memory's port held 512 messages.
  The interface whitelist binds every socket to 127.0.0.1: without it Fast DDS bound the input
  sockets to 0.0.0.0 and an output socket to each interface, so that datagrams from any host
  reached the loop's ports although it announced only 127.0.0.1.

  A participant announces itself every 0.1 s for its first 3 s (Fast DDS: 5 times in 0.5 s),
  then every 0.5 s (Fast DDS: 3 s). A participant that starts learns of the others from their
  announcements: with Fast DDS's, the processes of a run, started together, found each other
  only at the next 3 s announcement, and a process joining a running loop (the conformance
  kit, a restarted controller) waited as long. Measured here: a 0.25 s `nbc run` lockstep run's
  plant waited 2.3-3.0 s for its graph with the default, 0.38-0.43 s with this profile (0.45-0.76
  s with the 0.5 s period alone); the kit's first service call to a bridge up for 4 s 3.0-3.3
  s, 0.4 s. What it costs: one datagram per announcement to each of the 32 ports of a localhost
  participant, two a second once started.

  A reliable writer's heartbeat every 0.1 s instead of Fast DDS's 3 s: a reader acknowledges
  what it has, and asks for what it lacks, on a heartbeat. So a writer that waits for its
  readers' acknowledgements (the plant's step_timing at the end of a run) waited up to 3 s,
  however short the run, and a sample lost on a reliable topic was sent again only then.
  Measured here: wait_for_all_acked after 50 samples 2.3-2.9 s with the default, 0.07 s with
  this profile.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>neural_block_control_localhost</transport_id>
        <type>UDPv4</type>
        <sendBufferSize>4194304</sendBufferSize>
        <receiveBufferSize>4194304</receiveBufferSize>
        <maxInitialPeersRange>32</maxInitialPeersRange>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="neural_block_control_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>neural_block_control_localhost</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </defaultUnicastLocatorList>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
          <discovery_config>
            <initialAnnouncements>
              <count>30</count>
              <period>
                <sec>0</sec>
                <nanosec>100000000</nanosec>
              </period>
            </initialAnnouncements>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>500000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="neural_block_control_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>100000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>

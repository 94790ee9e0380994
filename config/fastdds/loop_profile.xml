<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The Fast DDS profile every process of `nbc run` gets (FASTRTPS_DEFAULT_PROFILES_FILE, the
  name Fast DDS 2.14 reads; docs/ros_interface.md, "QoS"). `nbc run --keep-env` with either
  profile variable keeps one's own instead.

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
    <participant profile_name="neural_block_control_participant" is_default_profile="true">
      <rtps>
        <builtin>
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

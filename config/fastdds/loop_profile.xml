<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The Fast DDS profile every process of `nbc run` gets (FASTRTPS_DEFAULT_PROFILES_FILE, the
  name Fast DDS 2.14 reads; docs/ros_interface.md, "QoS"). `nbc run --keep-env` with either
  profile variable keeps one's own instead.

  A reliable writer's heartbeat every 0.1 s instead of Fast DDS's 3 s: a reader acknowledges
  what it has, and asks for what it lacks, on a heartbeat. So a writer that waits for its
  readers' acknowledgements (the plant's step_timing at the end of a run) waited up to 3 s,
  however short the run, and a sample lost on a reliable topic was sent again only then.
  Measured here: wait_for_all_acked after 50 samples 2.3-2.9 s with the default, 0.07 s with
  this profile.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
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

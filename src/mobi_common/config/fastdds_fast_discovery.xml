<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profiles for quick, repeatable discovery on one host (ROS2_ON_PYPI.md): 20 initial
     announcements every 100 ms and a 1 s lease announcement period. Reliable writers send a
     heartbeat every 50 ms (Fast DDS's default is 3 s): a sample lost on a busy machine is repaired
     within tens of milliseconds, not seconds; a lockstep run would otherwise stall for seconds
     waiting for an answer that was sent. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="mobi_fast_discovery" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>20</count>
              <period><sec>0</sec><nanosec>100000000</nanosec></period>
            </initialAnnouncements>
            <leaseDuration><sec>10</sec></leaseDuration>
            <leaseAnnouncement><sec>1</sec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="mobi_reliable_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>

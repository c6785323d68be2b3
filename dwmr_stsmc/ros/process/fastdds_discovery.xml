<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS settings for the processes this package starts itself (tests, dwmr experiment,
     benchmarks; dwmr_stsmc.ros.process.rosenv points FASTRTPS_DEFAULT_PROFILES_FILE here unless the user
     set one). Only discovery is changed: a participant announces itself every 0.25 s (the
     default is every 3 s) and ten times 50 ms apart at start (the default: five, 100 ms).
     A process that joins a running one (a restarted node, a tool's probe) is then matched
     within about a second: with the defaults a service of a node started after the tool's
     own participant could take up to 3-4 s to be reachable. And a reliable writer asks for
     acknowledgements every 20 ms while it has unacknowledged messages (the default: every
     3 s), so that waiting for them (a node's last messages before it exits, its final zero
     command, dwmr play) takes milliseconds, not up to 3 s. Everything else, including
     ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, is as rmw_fastrtps sets it. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="dwmr_stsmc_discovery" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseDuration><sec>10</sec></leaseDuration>
          <leaseAnnouncement><sec>0</sec><nanosec>250000000</nanosec></leaseAnnouncement>
          <initialAnnouncements>
            <count>10</count>
            <period><sec>0</sec><nanosec>50000000</nanosec></period>
          </initialAnnouncements>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="dwmr_stsmc_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>20000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>

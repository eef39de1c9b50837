<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS default participant profile used by the launcher (rvd.system.launcher, through
  FASTRTPS_DEFAULT_PROFILES_FILE, only when that is not set already):
  * 150 initial participant announcements 20 ms apart (Fast DDS: 5, 0.1 s apart), so
    processes started up to three seconds apart discover each other within about 20 ms instead
    of at the next periodic announcement (1 s here); a campaign run's nodes start together and
    matched after a median 0.11 s instead of 0.19 s (measured with 100 20 ms apart against 30
    0.1 s apart; docs/benchmarks.md);
  * a participant lease of 4 s announced every 1 s (Fast DDS: 20 s and 3 s), so a process
    killed with SIGKILL leaves the ROS graph within 4 s: a restarted node of the same name is
    then not taken for an impostor by the graph guard (rvd_ros.graph_guard).
  ROS_AUTOMATIC_DISCOVERY_RANGE and ROS_DOMAIN_ID still apply.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="rvd_default_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseDuration><sec>4</sec></leaseDuration>
            <leaseAnnouncement><sec>1</sec></leaseAnnouncement>
            <initialAnnouncements>
              <count>150</count>
              <period><nanosec>20000000</nanosec></period>
            </initialAnnouncements>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>

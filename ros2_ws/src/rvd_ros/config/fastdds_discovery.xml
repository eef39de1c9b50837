<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS default participant profile used by scripts/run_system.py (through
  FASTRTPS_DEFAULT_PROFILES_FILE, only when that is not set already): 30 initial
  participant announcements 0.1 s apart instead of 5, so processes started a
  second or two apart discover each other at once instead of at the next periodic
  announcement (3 s). Nothing else changes; ROS_AUTOMATIC_DISCOVERY_RANGE and
  ROS_DOMAIN_ID still apply.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="rvd_default_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>30</count>
              <period><nanosec>100000000</nanosec></period>
            </initialAnnouncements>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>

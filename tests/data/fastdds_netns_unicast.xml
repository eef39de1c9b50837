<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of tests/test_two_hosts.py: unicast-only discovery over UDPv4 between the
  two network namespaces of the test ("plant host" 10.213.7.1, "controller host" 10.213.7.2,
  the two ends of a veth pair; the addresses exist only inside those namespaces).

  * Transports: only one UDPv4 transport (useBuiltinTransports false): no shared memory, so
    traffic cannot bypass the veth through /dev/shm (which namespaces share).
  * Discovery: no multicast at all. The metatraffic unicast locator below (address and port
    left to Fast DDS: every interface of the namespace, the well-known port of the domain and
    participant id) keeps Fast DDS from creating its default multicast locator, and the
    participant announcements go to the initial peers only, i.e. to the unicast discovery ports
    (participant ids 0 .. maxInitialPeersRange-1) of both namespace addresses.
  * 30 initial announcements 0.1 s apart (as share/rvd_ros/config/fastdds_discovery.xml), so
    processes started a moment apart match at once.

  Use with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT and ROS_STATIC_PEERS unset: in that mode
  rmw_fastrtps (Jazzy) takes the discovery and transport settings of this profile as they are
  (LOCALHOST would replace the transports with shared memory + UDP and add 127.0.0.1; SUBNET
  would add the multicast group 239.255.0.1 to the initial peers).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>rvd_netns_udp</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>8</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="rvd_netns_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>rvd_netns_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>30</count>
              <period><nanosec>100000000</nanosec></period>
            </initialAnnouncements>
          </discovery_config>
          <metatrafficUnicastLocatorList>
            <locator><udpv4/></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>10.213.7.1</address></udpv4></locator>
            <locator><udpv4><address>10.213.7.2</address></udpv4></locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>

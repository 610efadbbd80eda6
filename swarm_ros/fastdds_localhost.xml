<?xml version="1.0" encoding="UTF-8"?>
<!-- Localhost discovery over UDP only, for the lab's processes (swarmlab/procs.py,
     ros_environment): rmw_fastrtps's own LOCALHOST range always adds Fast DDS's shared-memory
     transport, whose segments and port locks a killed process leaves behind. What rmw_fastrtps
     (8.4) sets for LOCALHOST, less that transport: one UDPv4 transport on the loopback that
     tries 32 participants per domain, metatraffic on the loopback only (no multicast), and
     127.0.0.1 as the initial peer. Read with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT
     (rmw then leaves the transports to this profile) through FASTRTPS_DEFAULT_PROFILES_FILE
     (Fast DDS 2.14 reads that name, not FASTDDS_DEFAULT_PROFILES_FILE). -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>udp_localhost</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>32</maxInitialPeersRange>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="swarm_lab_localhost_udp" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports><transport_id>udp_localhost</transport_id></userTransports>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>

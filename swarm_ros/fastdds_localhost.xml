<?xml version="1.0" encoding="UTF-8"?>
<!-- Localhost discovery over UDP only, for the rival probes' children (swarm_ros/liveliness.py,
     _child_environment): each ends with os._exit, and a participant that ends so on Fast DDS's
     shared memory leaves its segment in /dev/shm and may leave a port's lock taken, after which
     others on the machine stop receiving. rmw_fastrtps's own LOCALHOST range always adds that
     transport, so this is what rmw_fastrtps (8.4) sets for LOCALHOST, less it: one UDPv4
     transport on the loopback that tries 32 participants per domain, metatraffic on the
     loopback only (no multicast), 127.0.0.1 as the initial peer. Read with
     ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT (rmw then leaves the transports to this
     profile) through FASTRTPS_DEFAULT_PROFILES_FILE (Fast DDS 2.14 reads that name, not
     FASTDDS_DEFAULT_PROFILES_FILE). The nodes themselves keep shared memory: over UDP only the
     lockstep loop made 24-40 % fewer steps a second. -->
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

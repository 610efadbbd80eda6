<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The lab's Fast DDS profile (swarmlab.toolchain.environment points
  the Fast DDS profile variables here unless the user set their own).

  Two changes from Fast DDS's defaults. First, a participant announces itself every
  second instead of every 3 s. A participant that joins a domain learns of
  some of the ones already there only from their periodic announcements
  (measured here, localhost discovery: a ninth participant saw the other eight
  0.3-2.4 s after its start with the default period, 0.2-1.5 s with 1 s), and
  a node's start-up checks (a second world on the domain, a second agent for a
  robot: swarm_ros.liveliness.others_alive) wait about 2 s for a rival to show.
  Second, a reliable writer with unacknowledged data sends its heartbeat every
  50 ms instead of every 3 s: a reader that refused samples (its keep-all
  history full: the recorder behind) asks for them again only on a heartbeat,
  and a world waiting for the recorder (sim_server.node's pacing) stalled for
  up to 3 s each time (measured: 20000 messages to a reader taking one per
  0.2 ms, paced every 50: 15.0 s with 3 s, 8.4 s with 50 ms, the reader's
  own pace). A writer whose readers have everything sends no heartbeats.
  rmw_fastrtps applies the ROS settings (domain, discovery range, transports)
  on top of this profile. Fast DDS 2.x reads FASTRTPS_DEFAULT_PROFILES_FILE,
  3.x FASTDDS_DEFAULT_PROFILES_FILE; the lab sets both unless one is set.
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <participant profile_name="swarm_lab" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseAnnouncement><sec>1</sec><nanosec>0</nanosec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="swarm_lab_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>

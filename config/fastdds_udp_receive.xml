<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of the anc_suite executables for LOCALHOST with ROS_STATIC_PEERS: rmw_fastrtps
  then configures LOCALHOST discovery itself and adds a shared-memory transport of its own, so the transports cannot be replaced. This profile makes
  the participant *receive* on UDPv4 only (user-data and discovery unicast locators, any address):
  it owns no shared-memory port, so no peer can block on it when it is SIGKILLed (see
  fastdds_profile.xml). It still sends over shared memory to peers that listen there.

  Not for SUBNET or SYSTEM_DEFAULT: an explicit discovery unicast locator removes Fast DDS's
  default multicast discovery locator, and two such processes never discover each other there.
  Under LOCALHOST, rmw_fastrtps removes multicast discovery anyway.
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <participant profile_name="anc_suite_udp_receive" is_default_profile="true">
      <rtps>
        <defaultUnicastLocatorList>
          <locator>
            <udpv4/>
          </locator>
        </defaultUnicastLocatorList>
        <builtin>
          <discovery_config>
            <!-- Announce this participant every 0.5 s (Fast DDS default: 3 s). A participant
                 that starts sends its first announcement before it receives anything, so the
                 immediate reply of a peer that discovers it is lost, and it learns of that peer
                 only at the peer's next announcement (Fast DDS 3.2, RTPSParticipantImpl::enable).
                 With the default, a new rclpy process (anc param, ros2 param, a user's script)
                 waited about 3 s for these nodes in some starts; now at most about 0.5 s. -->
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>500000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
          <metatrafficUnicastLocatorList>
            <locator>
              <udpv4/>
            </locator>
          </metatrafficUnicastLocatorList>
        </builtin>
      </rtps>
    </participant>
    <!-- Reliable writers announce their state every 50 ms (Fast DDS default: 3 s). With the
         default, each reliable remote reader of a 2 kHz topic stalled the plant's sample clock
         by 1-3 ms about twice a second (measured: 1 clock overrun in 10 s with no reader, 22
         with one bare subscriber of plant/y, 46 with two topics; 1 with 20 ms, 11 with 100 ms),
         and a lost sample waits up to a heartbeat period for its repair. realtime-2khz: late
         fraction 0.22 % and 0.31 % against 0.67 % and 0.51 % in alternating runs. -->
    <data_writer profile_name="anc_suite_writer" is_default_profile="true">
      <times>
        <heartbeat_period>
          <sec>0</sec>
          <nanosec>50000000</nanosec>
        </heartbeat_period>
      </times>
    </data_writer>
  </profiles>
</dds>

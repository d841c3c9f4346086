<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS participant profile of the anc_suite executables under
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (selected by
  anc_suite.dds.use_package_profile, which then sets the range to SYSTEM_DEFAULT so that
  rmw_fastrtps applies this profile as it is instead of adding its own shared-memory transport).

  It is what rmw_fastrtps configures for LOCALHOST, without shared memory: UDPv4 only (32 initial
  peer slots, as rmw_fastrtps), discovery by unicast to 127.0.0.1, no multicast (an explicit
  unicast discovery locator means no default multicast one). Peers started with plain LOCALHOST
  (ros2 CLI, the test harness) discover these processes and talk to them over UDPv4.

  Why no shared memory: a process SIGKILLed while it held the mutex of a shared-memory port (its
  own, or a peer's it was pushing into) leaves it locked, and every send to that port blocks the
  sending thread for a 1 s lock timeout until Fast DDS regenerates the port (see anc_suite/dds.py).
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>anc_suite_udpv4</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="anc_suite_localhost_udp" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>anc_suite_udpv4</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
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
          <initialPeersList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </initialPeersList>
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

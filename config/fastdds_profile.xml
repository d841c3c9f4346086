<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of the anc_suite executables for the discovery ranges SUBNET (ROS 2's default,
  ROS_AUTOMATIC_DISCOVERY_RANGE unset) and SYSTEM_DEFAULT, with or without ROS_STATIC_PEERS.
  anc_suite.dds.use_package_profile() points FASTDDS_DEFAULT_PROFILES_FILE here before rclpy.init,
  unless the user configured Fast DDS themselves.

  What it changes: the participant's only transport is UDPv4 (no shared-memory transport). It sets
  no locator: discovery stays Fast DDS's default (multicast 239.255.0.1 plus unicast on every
  interface), and rmw_fastrtps still adds ROS_STATIC_PEERS as initial peers under SUBNET. So these
  processes discover each other, default-configured participants (ros2 CLI, a user's own rclpy
  script) and participants on other hosts, exactly as a default participant would.

  Why no shared memory: a process SIGKILLed while one of its threads held the mutex of a
  shared-memory port (its own, which it takes several times per received message, or a peer's it
  was pushing into) leaves that mutex locked. Every later send to the port then blocks the sending
  thread for boost's 1 s lock timeout, again and again, until Fast DDS marks the port dead: the
  plant published nothing for 3-4 s (more than 6 s in CI) after its controller was killed. An
  anc_suite process neither owns nor writes into a shared-memory port.

  Transports, not locators: a profile that set UDPv4 unicast locators instead would remove the
  default multicast discovery locator too, and two such processes would never discover each other
  outside LOCALHOST (fastdds_udp_receive.xml, which does that, is only for LOCALHOST).
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>anc_suite_udpv4</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="anc_suite_udp" is_default_profile="true">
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

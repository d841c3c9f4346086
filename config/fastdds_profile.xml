<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS participant profile of the anc_suite executables (issue 7, README "Reliability") for
  every discovery range but plain LOCALHOST (that one gets fastdds_localhost.xml, no shared memory
  at all). anc_suite.dds.use_package_profile() points FASTDDS_DEFAULT_PROFILES_FILE here before
  rclpy.init, unless the user configured Fast DDS themselves (FASTDDS_DEFAULT_PROFILES_FILE,
  FASTRTPS_DEFAULT_PROFILES_FILE or RMW_FASTRTPS_USE_QOS_FROM_XML set, or another RMW).

  What it changes: the participant *receives* on UDPv4 only (user data and discovery unicast
  locators, any address; the range, multicast and initial peers stay what
  ROS_AUTOMATIC_DISCOVERY_RANGE and rmw_fastrtps make them). It still sends over shared memory to
  peers that listen there.

  Why: a process killed with SIGKILL while one of its threads held the mutex of its own
  shared-memory port (it takes that mutex several times per received message) leaves it locked.
  Every peer's send to that port then blocks in boost's interprocess_mutex::lock for its 1 s lock
  timeout, on the publishing thread, until Fast DDS marks the port dead and regenerates it: the
  plant's single executor thread published nothing for 3-4 s (6 s and more in CI) after the
  controller was killed. An anc_suite process owns no shared-memory port, so no peer can block on
  a dead anc_suite process.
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

<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for a suite spread over several hosts: UDPv4 on one address of this host,
  discovery by static peers only (no multicast), no shared memory and no data sharing.

  A template: replace @SELF@ with this host's address and @PEERS@ with one
    <locator><udpv4><address>ADDRESS</address></udpv4></locator>
  per host of the suite, this one included (participants on the same host find each other
  through it too), e.g. with sed (README, "Many hosts"). Then, on every host:
    FASTDDS_DEFAULT_PROFILES_FILE=<the filled file>  ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET
  (LOCALHOST would make rmw_fastrtps replace these transports by loopback ones.)
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>udp_host</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>@SELF@</address></interfaceWhiteList>
        <!-- static peers reach participant ids 0..7 on each address (Fast DDS's default: 4) -->
        <maxInitialPeersRange>8</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="multihost" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports><transport_id>udp_host</transport_id></userTransports>
        <!-- Port 0: the well-known port of each participant id. An explicit unicast
             metatraffic locator means no multicast one is created. -->
        <defaultUnicastLocatorList>
          <locator><udpv4><address>@SELF@</address></udpv4></locator>
        </defaultUnicastLocatorList>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>@SELF@</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            @PEERS@
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
    <!-- Same-host data sharing would bypass the network (and a partition of it). A heartbeat
         every 0.1 s (Fast DDS: 3 s) repairs a lost sample before the suite's keep-last-100
         history overwrites it: measured with 5 % loss and keep-last 10 at 20 Hz, 1 sample of
         300 was lost with 3 s. -->
    <data_writer profile_name="multihost_writer" is_default_profile="true">
      <qos><data_sharing><kind>OFF</kind></data_sharing></qos>
      <times><heartbeat_period><sec>0</sec><nanosec>100000000</nanosec></heartbeat_period></times>
    </data_writer>
    <data_reader profile_name="multihost_reader" is_default_profile="true">
      <qos><data_sharing><kind>OFF</kind></data_sharing></qos>
    </data_reader>
  </profiles>
</dds>

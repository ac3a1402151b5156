<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of the secure mode: TCPv4 with mutual TLS on one address of this host, the
  only transport (no UDP, no shared memory, no data sharing), discovery by static peers.

  A template, one per node (each node listens on a TCP port of its own):
    @SELF@   this host's address          @PORT@  this node's listening port
    @CA@     ca.cert.pem                  @CERT@  this host's HOST.cert.pem
    @KEY@    this host's HOST.key.pem     (all issued by kite-keystore)
    @PEERS@  one <locator><tcpv4><address>ADDRESS</address><physical_port>PORT</physical_port>
             </tcpv4></locator> per other node of the suite that this one dials: of each
             pair the one with the lower port (on equal ports, the lower address) dials; with
             nobody to dial, no <initialPeersList> at all (an empty one is an XML error, on
             which Fast DDS drops this whole profile and runs the node on UDP in the clear)
  and run the node with FASTDDS_DEFAULT_PROFILES_FILE=<the filled file> and
  ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT (README, "Secure mode"). `kite-keystore profile`
  fills it so.

  Both ends present a certificate and require the other's (VERIFY_PEER and
  VERIFY_FAIL_IF_NO_PEER_CERT) chained to @CA@: a peer without one never completes the TLS
  handshake, so it neither discovers the suite nor sends it data. TLS 1.2 or later only.
  Fast DDS falls back to plain TCP, with the log line "Error configuring TLS, using TCP
  transport without security", when a file does not load: test_secure.py shows a node
  without a certificate refused.
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>tls_tcp</transport_id>
        <type>TCPv4</type>
        <interfaceWhiteList><address>@SELF@</address></interfaceWhiteList>
        <listening_ports><port>@PORT@</port></listening_ports>
        <tls>
          <verify_file>@CA@</verify_file>
          <cert_chain_file>@CERT@</cert_chain_file>
          <private_key_file>@KEY@</private_key_file>
          <verify_mode>
            <verify>VERIFY_PEER</verify>
            <verify>VERIFY_FAIL_IF_NO_PEER_CERT</verify>
          </verify_mode>
          <options>
            <option>DEFAULT_WORKAROUNDS</option>
            <option>NO_COMPRESSION</option>
            <option>NO_SSLV2</option>
            <option>NO_SSLV3</option>
            <option>NO_TLSV1</option>
            <option>NO_TLSV1_1</option>
          </options>
        </tls>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="secure" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports><transport_id>tls_tcp</transport_id></userTransports>
        <builtin>
          <initialPeersList>
            @PEERS@
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="secure_writer" is_default_profile="true">
      <qos><data_sharing><kind>OFF</kind></data_sharing></qos>
      <times><heartbeat_period><sec>0</sec><nanosec>100000000</nanosec></heartbeat_period></times>
    </data_writer>
    <data_reader profile_name="secure_reader" is_default_profile="true">
      <qos><data_sharing><kind>OFF</kind></data_sharing></qos>
    </data_reader>
  </profiles>
</dds>

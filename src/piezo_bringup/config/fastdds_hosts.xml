<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile for the positioning graph across hosts (README "Two machines").
  Used by the launch file, piezo-launch and piezo-experiment (FASTDDS_DEFAULT_PROFILES_FILE)
  unless you set FASTDDS_DEFAULT_PROFILES_FILE yourself. Each setting and what it bought,
  measured on the two-host rig, is in the README.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <!-- A 1024-sample block is an 8 kB datagram (6 IP fragments at MTU 1500), a 4096-sample
           block 32 kB (23 fragments). The kernel's default socket buffers (208 kB) hold 26 or 6
           of them; after a stall or an outage 60 or more blocks arrive at once, and what a NIC
           drops then waits for a resend. 4 MiB (net.core.rmem_max / wmem_max must allow it).
           Not measurable on the test rig's veth, which drops nothing (README). -->
      <transport_descriptor>
        <transport_id>piezo_udpv4</transport_id>
        <type>UDPv4</type>
        <sendBufferSize>4194304</sendBufferSize>
        <receiveBufferSize>4194304</receiveBufferSize>
      </transport_descriptor>
      <!-- Shared memory between processes of one host, as Fast DDS's defaults have it. -->
      <transport_descriptor>
        <transport_id>piezo_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="piezo_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>piezo_shm</transport_id>
          <transport_id>piezo_udpv4</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
    <!-- A reliable writer tells its readers what they missed on its heartbeat, every 3 s by
         default. On a running stream the next sample makes a reader ask at once; the last blocks
         of a stream wait for the heartbeat: measured on the rig, the tail of a stream cut by an
         outage arrived 0.09-0.12 s after the link returned with 100 ms, 0.45-2.5 s without. -->
    <data_writer profile_name="piezo_data_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>100000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>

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
           block 32 kB (23 fragments). The kernel's default socket buffers (208 kB) hold about
           6 such blocks: a burst after a stall overflows them and the lost datagrams wait for
           a resend. 4 MiB (net.core.rmem_max / wmem_max must allow it) holds 128 of them. -->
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
    <!-- A reliable writer announces what it has (and so learns what a reader lost) on its heartbeat,
         every 3 s by default: a lost fragment then stalls the stream up to 3 s. 100 ms keeps a
         resend within the DAQ FIFO's lead. -->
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

<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS transport profile for tadf_ros on one machine: shared memory with segments large
  enough for whole frames (images, 32FC2 displacement fields, mesh markers), UDP for discovery
  and other hosts. Without it, Fast DDS sends samples over 512 KB by UDP, where best-effort
  subscribers lose most 640 x 512 images. tadf-bringup and tadf-demo point
  FASTRTPS_DEFAULT_PROFILES_FILE here unless it is already set. UDP between hosts: 4 MB socket
  buffers (capped by the kernel's net.core.rmem_max / wmem_max), since a large sample is lost
  when any of its datagrams is; with the default buffers most displacement fields were lost
  between two network namespaces (bench/bench_two_hosts.py).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>tadf_shm</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
      <maxMessageSize>33554432</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>tadf_udp</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="tadf_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>tadf_shm</transport_id>
        <transport_id>tadf_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>

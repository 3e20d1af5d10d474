<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for camera-sized messages (640x480 rgb8 = 0.9 MB, point clouds of several MB).

  Stock Fast DDS gives every participant a 512 KiB shared-memory segment: a 0.9 MB image does not
  fit, is cut into fragments, and a best-effort (sensor-data) reader loses whole images whenever a
  fragment is overwritten before it is read. This profile gives each participant a 64 MiB segment
  and lets one message be as large as 16 MiB, so an image travels as one piece.

  Both ends need it (the segment and the message size are the publisher's as well as the
  subscriber's): export it in the shell of the camera / bag player AND of the localizer:

      export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix ca_i2p_ros)/share/ca_i2p_ros/config/fastdds_profile.xml
      # from a checkout:  export FASTRTPS_DEFAULT_PROFILES_FILE=$PWD/config/fastdds_profile.xml

  `ca-i2p replay`, `make demo` and the tests set it for their own processes. UDPv4 stays for
  discovery and for peers on other hosts (messages larger than 64 KB then go in fragments).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>ca_i2p_shm_large</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
      <port_queue_capacity>512</port_queue_capacity>
      <maxMessageSize>16777216</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>ca_i2p_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>

  <participant profile_name="ca_i2p_large_messages" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>ca_i2p_shm_large</transport_id>
        <transport_id>ca_i2p_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>

<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profile of t1d_exercise_ap (t1d_ros/environment.py).
     Participants: the default transports (shared memory, UDPv4), but a shared-memory port is
     given up as blocked only after its reader has not taken a message for 30 s instead of
     1 s; a reader stalled for longer than 1 s (a recorder starved of CPU) otherwise never
     hears that writer again.
     Writers: reliable writers heartbeat every 5 ms instead of Fast DDS's 3 s, so a sample
     lost on its way to a reader is resent within milliseconds. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>t1d_ap_shm</transport_id>
      <type>SHM</type>
      <healthy_check_timeout_ms>30000</healthy_check_timeout_ms>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>t1d_ap_udpv4</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="t1d_ap_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>t1d_ap_shm</transport_id>
        <transport_id>t1d_ap_udpv4</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
  <data_writer profile_name="t1d_ap_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec><nanosec>5000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>

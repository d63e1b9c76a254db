<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profile of t1d_exercise_ap (t1d_ros/environment.py): reliable writers heartbeat
     every 5 ms instead of Fast DDS's 3 s, so a sample lost on its way to a reader is resent
     within milliseconds. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="t1d_ap_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec><nanosec>5000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>

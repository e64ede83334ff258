<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profile of the plant process (clutch_ros/ros/plant.py sets it unless the environment names
     another). Its reliable writers announce what they have sent every 50 ms instead of Fast DDS's 3 s:
     a lost sample is repaired within a few samples, and the acknowledgements the plant waits for at
     the end of a launch arrive in tens of milliseconds instead of up to 3 s. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_writer profile_name="clutch_ros_plant_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>

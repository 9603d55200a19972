<?xml version="1.0" encoding="UTF-8" ?>
<!-- The test process's own DDS writers (tests/conftest.py loads this for it alone; the nodes it
     starts run with Fast DDS's defaults): a heartbeat every 0.1 s instead of every 3 s, so that a
     node acknowledges what a test published within 0.1 s rather than at the next 3 s heartbeat. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <publisher profile_name="test_writers" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
    </times>
  </publisher>
</profiles>

<?xml version="1.0" encoding="UTF-8" ?>
<!-- The Fast DDS profile of every darkhole_ros process (darkhole_ros/environment.py, unless the
     user names another in FASTDDS_DEFAULT_PROFILES_FILE). A reliable writer repairs a sample a
     reader missed (its shared-memory port full on a loaded machine) only after its next
     heartbeat: 3 s by default, 2.4 s measured, longer than a loop step by 300x and than the
     recorder's idle_close; at 100 ms the same repair took 65 ms. -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <data_writer profile_name="darkhole_writer" is_default_profile="true">
      <times>
        <heartbeat_period><sec>0</sec><nanosec>100000000</nanosec></heartbeat_period>
      </times>
    </data_writer>
  </profiles>
</dds>

<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The test suite's Fast DDS profile (test/conftest.py sets it for every ROS process a test
  starts, and for the test process itself). Every participant announces an infinite lease:
  no participant then runs PDP::check_remote_participant_liveliness, the event-thread half of
  the deadlock eProsima/Fast-DDS#6502 (docs/testing.md). The cost, harmless in a test whose
  ROS domain is its own: a participant that dies without saying goodbye (SIGKILL) stays in
  its peers' graph.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="wmr_backstepping_tests" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseDuration>
            <sec>DURATION_INFINITY</sec>
          </leaseDuration>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>

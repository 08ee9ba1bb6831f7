<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The DDS participant of every process of a cell (the `cell` command points
  FASTRTPS_DEFAULT_PROFILES_FILE here, unless it is set already): a process that dies without
  saying goodbye (SIGKILL, a crash) is dropped from every other process's DDS graph when its
  lease ends, and only then does a client see its server gone (docs/nodes.md "Faults").
  Fast DDS's default lease is 20 s, announced every 3 s; here 2 s, announced every 0.5 s, so a
  killed perception or driver is noticed within about 2 wall s (four announcements may be
  missed before a live process is taken for dead). Everything else stays as rmw_fastrtps sets it.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="regrasp_cell_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseDuration>
            <sec>2</sec>
            <nanosec>0</nanosec>
          </leaseDuration>
          <leaseAnnouncement>
            <sec>0</sec>
            <nanosec>500000000</nanosec>
          </leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>

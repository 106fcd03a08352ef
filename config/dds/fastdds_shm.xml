<?xml version="1.0" encoding="UTF-8" ?>
<!--
  dcdea_ros: the Fast DDS participant profile our programs use when Fast DDS is on its defaults
  (dcdea_ros/fastdds.py decides; DCDEA_FASTDDS_PROFILE=off keeps Fast DDS's own defaults).

  The same transports as Fast DDS's builtin default (shared memory + UDPv4), with a larger
  shared-memory segment (the sender's buffer pool, default 512 KiB) and a longer listening-port
  queue (the receiver's, default 512 descriptors). With the defaults, one recorder taking two
  devices at 1 kHz on every topic (~29 k msg/s) lost samples in 6 runs of 16 on an idle 2-core
  machine (up to 0.7 %: the buffers or port slots ran out during a burst, and the repair came too
  late for the writers' keep-last history); with both sides on this profile, 0 lost in 28 runs of
  28. Either change alone did not help. Measured: docs/RECORDING.md (recorder benchmark).

  The default DataWriter profile sets a 10 ms NACK suppression (Fast DDS's default is 0). With 0,
  every sample a reliable writer sends to a remote reader arms that reader's suppression timer,
  which expires at once: one wake-up of the writer's event thread per sample and reader (~15-20 us
  of CPU on the 2-core VM, a third of the publish). With 10 ms the timer is armed at most once per
  10 ms. What it changes: a NACK for a sample sent less than 10 ms earlier is ignored (the sample
  may still be in flight) and the repair waits for the next heartbeat; at 1 kHz that is well
  inside the keep-last 1000 history of the outputs. Measured: docs/RECORDING.md (lockstep bench:
  controller_node + recorder at 1 kHz, +15-30 % in 4 pairs; two devices recorded, 0 lost).

  For programs of your own (a C++ controller, another recorder) on the same machine:
    export FASTDDS_DEFAULT_PROFILES_FILE=<prefix>/share/dcdea_ros/config/dds/fastdds_shm.xml
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>dcdea_shm</transport_id>
        <type>SHM</type>
        <segment_size>8388608</segment_size>
        <port_queue_capacity>8192</port_queue_capacity>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>dcdea_udpv4</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="dcdea_ros_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>dcdea_shm</transport_id>
          <transport_id>dcdea_udpv4</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
    <data_writer profile_name="dcdea_ros_data_writer" is_default_profile="true">
      <times>
        <nack_supression_duration>
          <sec>0</sec>
          <nanosec>10000000</nanosec>
        </nack_supression_duration>
      </times>
    </data_writer>
  </profiles>
</dds>

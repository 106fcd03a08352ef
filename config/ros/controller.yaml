# controller_node parameters (docs/ROS_NODES.md). A preset loads the waveform fields;
# fields given explicitly here win over the preset.
/**/dcdea_controller:
  ros__parameters:
    preset: leg_energy_recovery
    publish_rate_hz: 1000.0
    enabled: true

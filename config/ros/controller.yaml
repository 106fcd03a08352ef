# controller_node parameters (docs/ROS_NODES.md). A preset loads the waveform fields;
# fields given explicitly here win over the preset.
/**/dcdea_controller:
  ros__parameters:
    preset: leg_energy_recovery
    publish_rate_hz: 0.0  # 0: at each edge + a keep-alive every keep_alive_s (a fixed rate: > 0)
    keep_alive_s: 0.1
    enabled: true

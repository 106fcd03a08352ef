# sim_node parameters (docs/ROS_NODES.md). "/**" matches the node in any namespace.
# Model parameters (section.field, e.g. electrical.series_resistance_ohm) may be added here too;
# they default to the scene's values and are read-only while running.
/**/dcdea_sim:
  ros__parameters:
    scene: leg_energy_recovery
    solver: ros2
    control_rate_hz: 1000.0
    publish_rate_hz: 250.0
    max_voltage_v: 4000.0
    command_timeout_s: 0.5
    timeout_ramp_v_per_s: 10000.0
    real_time_factor: 1.0
    publish_clock: false
    lockstep: false

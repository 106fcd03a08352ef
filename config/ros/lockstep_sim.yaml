# sim_node owning /clock, in lockstep with a controller, as fast as possible.
/**/dcdea_sim:
  ros__parameters:
    publish_clock: true
    lockstep: true
    lockstep_period_steps: 1
    lockstep_timeout_s: 1.0
    lockstep_channels: both
    real_time_factor: 0.0
    control_rate_hz: 1000.0
    publish_rate_hz: 250.0  # free-running only; in lockstep:
    lockstep_publish_rate_hz: 0.0  # 0: outputs once per handshake (the controller rate)
    lockstep_clock_every_step: false  # /clock at the handshake instants only

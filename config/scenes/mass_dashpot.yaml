name: mass_dashpot
description: >
  Section 4 / Figs 11-18: the DCDEA drives a horizontal mass M = 10 g and a dashpot c at 1 Hz.
fidelity: {electrical: rc_leak, material: maxwell, capacitance: constant, force_model: eq7, inertia: dynamic}
parameters:
  load: {kind: mass_dashpot, mass_kg: 0.010, damping_n_s_per_m: 10.0, gravity_on: false}
drive: {preset: energetic_1hz}
duration_s: 6.0
dropped: >
  nothing (gravity is absent because the motion is horizontal). Cheaper variants, measured against this scene: electrical ideal 7.1 % stroke / 22 % W_out error, material elastic 22 % / 160 %, viscous 3.6 % / 14 %, for 1.1-1.2x less cost (docs/SOLVERS.md)
observables: [stroke_m, velocity_m_per_s, input_power_w]

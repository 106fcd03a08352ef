name: leg_squat
description: >
  Fig 20: the three-segment leg squats under its body weight, 1 Hz square drive, 50 % duty.
  Set load.mass_kg to 0.005 for the 5 g payload of Fig 20(b).
fidelity: {electrical: rc_leak, material: maxwell, capacitance: constant, force_model: eq7, inertia: dynamic}
parameters:
  load: {kind: leg, mass_kg: 0.0, gravity_on: true}
drive: {kind: square, amplitude_v: 3000.0, frequency_hz: 1.0}
duration_s: 6.0
dropped: nothing
observables: [knee_angle_rad, stroke_m]

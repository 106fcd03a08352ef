name: leg_energy_recovery
description: >
  Fig 21: the leg's 2 s cycle; Phi_I on 0-1 s, both off 1-1.2 s (passive gap: the stored
  strain energy lifts the leg), Phi_II on 1.2-2 s.
fidelity: {electrical: rc_leak, material: maxwell, capacitance: constant, force_model: eq7, inertia: dynamic}
parameters:
  load: {kind: leg, mass_kg: 0.0, gravity_on: true}
drive: {preset: leg_energy_recovery}
duration_s: 8.0
dropped: nothing
observables: [knee_angle_rad, strain_energy_j]

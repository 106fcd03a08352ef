name: quasi_static
description: >
  Section 3.3 / Fig 6: the force-stroke balance without inertia, viscoelasticity or the
  electrical response (ideal port: Phi_DEA = Phi_in). The only state is d, found by Newton.
fidelity: {electrical: ideal, material: elastic, capacitance: constant, force_model: eq7, inertia: quasi_static}
parameters:
  load: {kind: none, gravity_on: false}
drive: {kind: square, amplitude_v: 3000.0, frequency_hz: 0.25}
duration_s: 8.0
dropped: >
  inertia, both viscous branches, the RC port and leakage. Stroke is the equilibrium stroke;
  it over-predicts the dynamic stroke of the full model at every frequency (measured in dcdea bench).
observables: [stroke_m]

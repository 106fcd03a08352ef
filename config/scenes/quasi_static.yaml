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
  inertia, both viscous branches, the RC port and leakage (one algebraic state, Newton each step).
  Against the full bare scene (gravity off) at 0.25 Hz 3 kV it over-predicts the dynamic stroke:
  RMS stroke error 23 % of the peak-to-peak, strain energy 45 %, for a 1.4x lower cost per step
  (dcdea bench, docs/SOLVERS.md).
observables: [stroke_m]

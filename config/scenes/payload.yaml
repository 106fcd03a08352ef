name: payload
description: >
  Section 3.5 / Fig 10: the vertical DCDEA lifts a payload under gravity (default 40 g),
  0.25 Hz 3 kV square drive.
fidelity: {electrical: rc_leak, material: maxwell, capacitance: constant, force_model: eq7, inertia: dynamic}
parameters:
  load: {kind: payload, mass_kg: 0.040, gravity_on: true}
drive: {preset: characterisation_0p25hz}
duration_s: 12.0
dropped: nothing
observables: [stroke_m]

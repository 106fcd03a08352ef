name: bare
description: >
  The DCDEA alone, vertical, driven by the 0.25 Hz 3 kV antagonistic square wave of
  section 3.4 (Figs 7-9). Full fidelity: RC port with leakage, three-branch membrane, inertia.
fidelity: {electrical: rc_leak, material: maxwell, capacitance: constant, force_model: eq7, inertia: dynamic}
parameters:
  load: {kind: none, gravity_on: true}
drive: {preset: characterisation_0p25hz}
duration_s: 8.0
dropped: >
  nothing (the paper's full fidelity). Cheaper variants via fidelity overrides, measured against this scene: electrical ideal 3.9 % stroke / 5.7 % strain-energy error, rc (no leakage) 0.4 % / 1.3 %, material elastic 17 % / 34 %, viscous 6.4 % / 20 %, each for only 1.0-1.1x less cost (docs/SOLVERS.md)
observables: [stroke_m, current_top_a, current_bottom_a, strain_energy_j]

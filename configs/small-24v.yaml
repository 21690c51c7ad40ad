# yaml-language-server: $schema=scenario.schema.json
# A motor that is not the paper's: a small 24 V permanent-magnet DC motor with a 14:1 gearhead driving a light
# load. ILLUSTRATIVE parameters in the range of a 20 W, 24 V precious-metal-brush motor (terminal resistance, inductance,
# torque constant, rotor inertia and friction of that class), not one datasheet. The controllers run on their
# defaults (docs/controllers.md); docs/tuning.md tunes the PID for this plant.
name: small-24v
description: "Small 24 V motor + 14:1 gearhead, 1 ms sampling, load step, speed noise (not the paper's plant)"
seed: 1
sampling_time: 0.001
duration: 2.0
plant:
  initial_state: rest
  parameters:
    k_e: 0.0235          # V s/rad (speed constant about 407 rpm/V)
    k_m: 0.0235          # N m/A
    R: 2.32              # Ohm
    L: 0.238e-3          # H
    J_e: 3.06e-4         # kg m^2 at the output shaft: 14^2 x 1.05e-6 (rotor) + 1e-4 (load)
    b_e: 5.0e-4          # N m s/rad at the output shaft
    eta: 14.0            # gear ratio
reference:
  initial: 0.0
  transitions:
    - {start: 0.1, end: 0.4, to: 40.0}
    - {start: 1.3, end: 1.5, to: 20.0}
load_torque:
  kind: step
  time: 0.8
  magnitude: 0.3        # N m at the output shaft (the stall torque at 24 V is 3.4 N m)
measurement_noise:
  speed_std: 0.05       # rad/s
input_limits: {min: -24.0, max: 24.0}
metrics:
  output: "true"
controllers:
  - label: LQI
    type: lqi
  - label: PID
    type: pid
  - label: MPC_o
    type: flat_mpc
    params: {order: 0}
  - label: MPC_p
    type: flat_mpc
    params: {order: 4}

# yaml-language-server: $schema=scenario.schema.json
# Robustness to gear backlash and Coulomb friction (docs/robustness.md, docs/nonlinearities.md): the calibrated
# Case II (configs/case2.yaml) on 8 noise realisations, with a speed reversal added (+2.335 -> -2.335 rad/s over
# 20-24.5 s) so that the torque through the gear mesh changes sign: under Case II's one-way load alone the teeth
# never separate and backlash has no effect at all. 10 sub-steps per sample for the nonlinear plant.
#   motorbench sweep configs/robustness-backlash.yaml --set plant.backlash=0,0.01,0.02,0.05
#   motorbench sweep configs/robustness-backlash.yaml --set plant.coulomb_friction=0,0.5,2
extends: case2.yaml
name: robustness-backlash
description: "Case II (calibrated) with a speed reversal, for backlash and friction sweeps: 8 seeds, 10 sub-steps"
paper_table: null     # not a reproduction of a published table
variant: robustness   # motorbench report judges the paper's claims on these folders apart from the cases
seeds: [1, 2, 3, 4, 5, 6, 7, 8]
overrides:
  reference.transitions: [{start: 1.0, end: 5.5, to: 2.335}, {start: 20.0, end: 24.5, to: -2.335}]
  plant.substeps: 10
  plant.coulomb_smoothing: 0.01   # rad/s: tanh friction, no chatter at zero speed

# yaml-language-server: $schema=scenario.schema.json
# Robustness to an inertia error (docs/robustness.md): the calibrated Case II (configs/case2.yaml) on 8 noise
# realisations; the sweep varies the TRUE plant's J_e while every controller keeps the design value of Table 2.
#   motorbench sweep configs/robustness-Je.yaml --set plant.mismatch.J_e=-0.3,-0.15,0,0.15,0.3
# (about 30 s on 2 cores: 5 errors x 4 controllers x 8 seeds = 160 closed loops of 50 s at Ts = 10 ms)
extends: case2.yaml
name: robustness-Je
description: "Case II (calibrated) for the J_e robustness sweep: 8 seeds, plant.mismatch.J_e set by the sweep"
paper_table: null     # not a reproduction of a published table
variant: robustness   # motorbench report judges the paper's claims on these folders apart from the cases
seeds: [1, 2, 3, 4, 5, 6, 7, 8]

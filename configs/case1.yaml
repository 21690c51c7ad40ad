# yaml-language-server: $schema=scenario.schema.json
# Case I (paper Sec. 5.1, Table 3): a constant 3.5 N m load applied abruptly at 8 s, noise-free measurements.
# Variant: CALIBRATED (the default); see configs/case2.yaml for the meaning of INFERRED / CALIBRATED.
extends: case2.yaml
name: case1
description: "Case I, 3.5 N m load step at 8 s, noise-free (calibrated variant)"
paper_table: Table 3
sampling_time: 0.01            # INFERRED: the paper gives Ts only for Cases II/III; Case III is 'Case II at 1 ms'
load_torque:
  kind: step                   # printed: 3.5 N m, eight seconds after the motion starts
  time: 8.0
  magnitude: 3.5
measurement_noise:
  speed_std: 0.0               # printed: noise-free in Case I

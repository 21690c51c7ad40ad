# yaml-language-server: $schema=scenario.schema.json
# Case III (paper Sec. 5.3, Table 5): Case II at Ts = 1 ms, same weights and tuning (the paper retunes nothing).
# Variant: CALIBRATED (the default); see configs/case2.yaml for the meaning of INFERRED / CALIBRATED.
extends: case2.yaml
name: case3
description: "Case III, Case II at Ts = 1 ms (calibrated variant)"
paper_table: Table 5
sampling_time: 0.001           # printed (Sec. 5.3)

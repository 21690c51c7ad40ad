# yaml-language-server: $schema=scenario.schema.json
# Operating limits (beyond the paper; docs/constraints.md): Case III's plant, noise and tuning with a drive's limits.
# Variant: CONSTRAINED. The reference transition is fast (0 -> 2.335 rad/s in 0.1 s: ~23 A and ~25 V unconstrained),
# the load steps at 4 s; the MPCs plan with the current and input-rate limits, LQI and PID do not know them. The
# plant saturates the voltage only: a current above current_max is a real violation (metrics.csv: i_peak, ...).
extends: case3.yaml
name: limits-case3
description: "Case III with a 22 V box, a 7.5 A current limit and a 300 V/s input-rate limit (constrained variant)"
paper_table: null              # not a reproduction of a published table
variant: constrained
duration: 8.0
reference:
  initial: 0.0
  transitions:
    - {start: 1.0, end: 1.1, to: 2.335}   # Case II's level, 45x faster
load_torque:
  kind: step                   # 4 N m, then +26 N m at 4 s (the steady current goes from ~2.9 A to ~6.8 A)
  initial: 4.0
  time: 4.0
  magnitude: 26.0
  ar1: {alpha: 0.94, sigma: 0.25}   # Case II's AR(1) part (87)
input_limits: {min: -22.0, max: 22.0}   # below the ~25 V the transition needs: LQI and PID saturate
constraints:
  current_max: 7.5             # A: binds in the transition (23 A unconstrained) and after the load step
  input_rate_max: 300.0        # V/s = 0.3 V per 1 ms sample (the unconstrained MPC_p moves up to 4 V per sample)
  current_soft: true           # exact penalty; slack_weight 1e8 is ~11x the largest multiplier norm met

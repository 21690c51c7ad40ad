# yaml-language-server: $schema=scenario.schema.json
# Order sweep (paper Sec. 4.6, Algorithm 1, Table 1, Figure 3), CALIBRATED variant (the default of
# `motorbench sweep-order`).
# Base signals: Case III's load torque and noise realisation at Ts = 1 ms (INFERRED; the paper says only "the same
# load torque profile and measurement noise sequence" and a constant reference). Evidence for 1 ms rather than
# Case II's 10 ms (docs/reproduction.md, "Table 1"): at 10 ms the speed carries too little information about tau_L
# (1 N m moves it by 0.0134 rad/s, below the 0.015 rad/s noise of each sample) for any filter to reach Table 1's
# p >= 1 RMSE of 0.26 on top of the AR(1) term (sigma 0.25 N m): the best of every tuning scanned is 0.33. At 1 ms
# the AR(1) term (correlation time 16 ms) is beyond any speed-based estimate and sets the floor, the smooth part
# is tracked, and the RMSE bound is about 0.27.
# Open loop at the constant reference y* = reference.initial = 0 (INFERRED: Table 1's e_max = 2.885 N m equals
# tau_L(0) for every p >= 1, i.e. the estimate starts at 0 and never overshoots, which x_hat(0) = 0 allows only if
# the output starts where the filter does). The filters are MPC_p's (configs/case2.yaml), with Qw and P(0) built
# per order by the same rule. The closed-loop variant runs MPC_p on Case III for each order.
extends: case3.yaml
name: sweep-order
description: "Order sweep, Algorithm 1 (calibrated variant)"
paper_table: Table 1
order_sweep:
  orders: [0, 1, 2, 3, 4, 5]
  controller: MPC_p
  signals: open_loop

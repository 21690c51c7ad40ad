# yaml-language-server: $schema=scenario.schema.json
# Order sweep, PAPER-LITERAL variant: configs/sweep-order.yaml with the Kalman tuning (74)-(75) as printed for
# every order (the rule of estimation.scaled_covariances) and tau_hat by the static map of (17).
extends: sweep-order.yaml
name: sweep-order-paper-literal
variant: paper-literal
description: "Order sweep, paper-literal variant"
overrides:
  controllers.MPC_p.params.qw_scale: 1.0
  controllers.MPC_p.params.p0_scale: 1.0
  controllers.MPC_p.params.ustar: zero
  controllers.MPC_p.params.reference_sampling_time: null
  controllers.MPC_p.params.qw_steps: null
  controllers.MPC_p.params.kalman_start: posterior   # (70)-(72) from x(0|0) = 0, P(0|0) = P(0) as printed
  # the saturated steps' QP: the default qp_solver, as in case*-paper-literal.yaml
  metrics.tau_hat: static
  # No closed-loop variant: with the literal tuning at 1 ms the MPC saturates for p >= 3 and the six closed loops
  # take a minute; configs/case3-paper-literal.yaml shows the closed loop at p = 4.
  order_sweep.closed_loop: false

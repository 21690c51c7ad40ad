# yaml-language-server: $schema=scenario.schema.json
# Case I, PAPER-LITERAL variant: the calibrated case1.yaml with every printed value taken literally where the
# calibrated variant reads the print differently (docs/reproduction.md): the Kalman tuning (74)-(75) unscaled,
# u* = 0 in (28) (the regulation form (31)-(32)), metrics on the "real" output (the text after (79)), tau_hat by
# the static map of (17). Values the paper does not print (profile, T, gains of the baselines) stay as inferred.
extends: case1.yaml
name: case1-paper-literal
variant: paper-literal
description: "Case I, paper-literal variant"
overrides:
  controllers.MPC_p.params.qw_scale: 1.0     # (74) as printed
  controllers.MPC_p.params.p0_scale: 1.0     # (75) as printed
  controllers.MPC_p.params.ustar: zero       # (28) with u* = 0
  controllers.MPC_p.params.reference_sampling_time: null   # (74) per sample at every Ts, as printed
  controllers.MPC_p.params.qw_steps: null    # (74)'s ratio 1e-2 between successive disturbance entries
  controllers.MPC_o.params.qw_scale: 1.0     # the paper gives no MPC_o tuning: the (74)-(75) rule for p = 0
  controllers.MPC_o.params.p0_scale: 1.0
  controllers.MPC_o.params.ustar: zero
  controllers.MPC_o.params.reference_sampling_time: null
  controllers.MPC_o.params.qw_steps: null
  controllers.MPC_p.params.kalman_start: posterior   # (70)-(72) from x(0|0) = 0, P(0|0) = P(0) as printed
  controllers.MPC_o.params.kalman_start: posterior
  # the saturated steps' QP: the default qp_solver, the exact active set first (KKT-certified), PIQP (polished)
  #   only where it does not settle
  controllers.LQI.params: {q_speed: 0.2316, q_current: 0.1330, q_integral: 189.0, r: 1.0, feedforward: none}   # (45) as printed; weights CALIBRATED for it
  metrics.output: "true"                     # "the difference between the desired and real output"
  metrics.tau_hat: static                    # tau_hat = -(J_e L / R) xi_hat, dtau/dt neglected in (17)

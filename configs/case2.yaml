# yaml-language-server: $schema=scenario.schema.json
# Case II (paper Sec. 5.2, Table 4): time-varying load (85)-(86) plus AR(1) (87)-(88), measurement noise (89),
# Ts = 10 ms. Variant: CALIBRATED (the default). Table 2's plant as printed; values the paper leaves out are INFERRED
# (from the published numbers, with the evidence in docs/reproduction.md) or CALIBRATED (fitted to the published
# tables by `python -m motorbench.calibration`), and the printed Kalman tuning (74)-(75) is replaced by four fitted
# values (qw_scale, qw_steps, p0_scale, reference_sampling_time, below). The published cells each value was taken
# from are listed in motorbench/data/fitted_values.yaml: those cells are not independent evidence.
name: case2
description: "Case II, time-varying + AR(1) load, noise, Ts = 10 ms (calibrated variant)"
paper_table: Table 4
variant: calibrated
controller_defaults: paper     # params a controller does not give keep the built-in values (not the plant-derived
                               #   'auto' rules of docs/controllers.md); every variant extending this file inherits it
seed: 1
sampling_time: 0.01            # printed (Sec. 5.2)
duration: 50.0                 # INFERRED: MPC_p's ITAE ~ IAE * T / 2 and its IAE sits on the noise floor 0.012 T
plant:
  initial_state: rest          # INFERRED: the filters start at x_hat(0) = 0 (Sec. 4.5), i.e. a plant at rest
reference:                     # INFERRED: one Bezier transition 0 -> 2.335 rad/s over [1, 5.5] s: the level from
  initial: 0.0                 #   ||u||2 of Cases II/III, the length from the ||du||2 of LQI and MPC_o in II/III
  transitions:
    - {start: 1.0, end: 5.5, to: 2.335}
load_torque:
  kind: composite              # (85)-(86): tau0, alpha1, alpha2, A_tau, omega, t_sw, tau_c printed; c_tau for continuity
  ar1: {alpha: 0.94, sigma: 0.25}   # (87), printed
measurement_noise:
  speed_std: 0.015             # (89), printed
input_limits: {min: -48.0, max: 48.0}   # INFERRED: the 48 V rating of the Maxon DC 218009 (never reached here)
metrics:
  output: measured             # INFERRED: the IAE/ITAE of MPC_p are the noise floor of the measured output
  tau_hat: first_order         # motorbench's choice: exact discrete inversion of (17) (flat.TorqueReconstructor)
controllers:
  - label: LQI
    type: lqi
    # feedforward: flat, INFERRED: (45) about the flat reference trajectory, u = u* - K_xe (x_e - x_e*) - k_I x_I.
    #   The published LQI rows have no transition-lag error (Case I ITAE/IAE = 16.5 s: the error comes after the
    #   8 s load step); the pure feedback (45) as printed cannot track the reference that closely (its best fit has
    #   NRMSE 2.2x, ITAE 0.2-0.6x the paper's; docs/reproduction.md). The paper-literal variant keeps (45).
    # Weights CALIBRATED (not printed): best fit to the LQI rows of Tables 3-5 with the feed-forward.
    params: {q_speed: 0.3257, q_current: 0.0174, q_integral: 0.03312, r: 1.0, feedforward: flat}
  - label: PID
    type: pid
    # CALIBRATED (gains not printed): best fit to the PID rows of Tables 3-5; kp, kd are pinned by ||du||2 under noise,
    # ki by Case I's IAE (integral identity); Cases II/III IAE then stay at ~0.5x the paper's (docs/reproduction.md)
    params: {kp: 0.001, ki: 1.082, kd: 0.0075}
  - label: MPC_o
    type: flat_mpc
    # The offset-free MPC is the p = 0 case of the same controller with the same tuning (the paper gives none for it).
    params: {order: 0, horizon: 100, qy: 1.0e5, qu: 1.0, qw_scale: 7.0e-10, qw_steps: [0.3, 1.0e-4], p0_scale: 1.0e-5,
             reference_sampling_time: 0.01}
  - label: MPC_p
    type: flat_mpc
    # N, Qy, Qu printed. Kalman: (74)-(75) with R_v = sigma_y^2 as printed, the disturbance covariances CALIBRATED
    # to Table 1 (the order sweep, configs/sweep-order.yaml, runs this same filter):
    #   qw_scale 7e-10 scales Qw: Table 1's p = 0 RMSE (1.060 vs 1.0748);
    #   qw_steps [0.3, 1e-4]: Qw of d_1 is 0.3 x that of d_0 (p = 1 RMSE 0.287 vs 0.2675), each further order 1e-4
    #     x the one before (printed: 1e-2 throughout), so p >= 2 add almost nothing (Table 1's "saturation");
    #   p0_scale 1e-5 scales P(0) (pattern as printed): the start-up transient, where most of Sum du^2 comes from;
    #     the smallest decade that keeps Table 1's p = 1 RMSE within 10 % (1e-6: +11.5 %);
    #   reference_sampling_time: Qw and P(0) are per 10 ms sample and carried to Ts = 1 ms as a continuous-time
    #     white-noise model of the chain (the printed per-sample numbers make the 1 ms filter 10x faster in real time).
    # docs/reproduction.md has the scans and the evidence behind these values.
    params: {order: 4, horizon: 100, qy: 1.0e5, qu: 1.0, qw_scale: 7.0e-10, qw_steps: [0.3, 1.0e-4], p0_scale: 1.0e-5,
             reference_sampling_time: 0.01}
order_sweep:
  controller: MPC_p

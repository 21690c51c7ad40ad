# Every value the shipped configs INFER from the paper's published numbers, CALIBRATE (fit) to them, or change as a
# DEVIATION, with the published cells (data/paper_tables.csv) it was taken from. Read by motorbench.fitted: the
# report marks a cell "fitted" in a variant when a value of that variant lists it (it is then not independent
# evidence there) and "predicted" otherwise; motorbench.heldout refits the values on a declared subset of cells.
#
# name      what the value is (as docs/reproduction.md names it)
# keys      the config keys it sets (dotted, as in `overrides:`)
# variants  the reproduction variants (config key `variant`) that ship it
# shipped   the shipped value(s), as text
# kind      INFERRED (read off the published numbers by an argument), CALIBRATED (a numerical fit), DEVIATION (a
#           change of the printed model, fitted), CHOICE (not taken from any published number: no cells)
# cells     the published cells it was taken from: table, rows (list, or "*" = every printed row), metrics (list,
#           or "*" = every printed metric of the table)
# how       the argument or fit, in one line (docs/reproduction.md has the evidence)
values:
  - name: simulation length T
    keys: [duration]
    variants: [calibrated, forensic, paper-literal]
    shipped: "50 s"
    kind: INFERRED
    cells:
      - {table: Table 4, rows: [MPC_p], metrics: [iae, itae]}
      - {table: Table 5, rows: [MPC_p], metrics: [iae, itae]}
    how: "MPC_p's IAE and ITAE sit on the measured-noise floor E|n| T and E|n| T^2 / 2 (E|n| = 0.015 sqrt(2/pi))"
  - name: metrics on the measured output
    keys: [metrics.output]
    variants: [calibrated, forensic]
    shipped: measured
    kind: INFERRED
    cells:
      - {table: Table 4, rows: [MPC_p], metrics: [iae, itae]}
      - {table: Table 5, rows: [MPC_p], metrics: [iae, itae]}
    how: "the same noise-floor match; on the true output the published MPC_p IAE/ITAE ratios do not fit"
  - name: reference level
    keys: ["reference.transitions[0].to"]
    variants: [calibrated, paper-literal]
    shipped: "2.335 rad/s"
    kind: INFERRED
    cells:
      - {table: Table 4, rows: "*", metrics: [u_l2]}
      - {table: Table 5, rows: "*", metrics: [u_l2]}
    how: "||u||2 of the ideal input (48) plus load compensation equals the published ||u||2 of Cases II/III"
  - name: reference transition
    keys: ["reference.transitions[0].start", "reference.transitions[0].end"]
    variants: [calibrated, forensic, paper-literal]
    shipped: "[1, 5.5] s"
    kind: INFERRED
    cells:
      - {table: Table 4, rows: [LQI, MPC_o], metrics: [du_l2]}
      - {table: Table 5, rows: [LQI, MPC_o], metrics: [du_l2]}
    how: "the reference-driven ||du||2 of the ideal input equals the noise-insensitive ||du||2 of LQI and MPC_o"
  - name: plant starts at rest
    keys: [plant.initial_state]
    variants: [calibrated, forensic, paper-literal]
    shipped: rest
    kind: INFERRED
    cells:
      - {table: Table 1, rows: ["1", "2", "3", "4", "5"], metrics: [emax_tau]}
    how: "e_max = tau_L(0) for every p >= 1: the estimate starts at 0 and never overshoots"
  - name: order-sweep signals
    keys: [sampling_time, order_sweep.signals]
    variants: [calibrated, forensic, paper-literal]
    shipped: "Case III's load and noise at 1 ms, open loop at y* = 0"
    kind: INFERRED
    cells:
      - {table: Table 1, rows: ["1", "2", "3", "4", "5"], metrics: [rmse_tau]}
    how: "at 10 ms no tuning reaches Table 1's p >= 1 RMSE; at 1 ms the AR(1) term sets a floor of about 0.27"
  - name: PID gains
    keys: [controllers.PID.params.kp, controllers.PID.params.ki, controllers.PID.params.kd]
    variants: [calibrated, paper-literal]
    shipped: "kp 0.001, ki 1.082, kd 0.0075"
    kind: CALIBRATED
    cells:
      - {table: Table 3, rows: [PID], metrics: [nrmse, iae, itae, du_l2]}
      - {table: Table 4, rows: [PID], metrics: [nrmse, iae, itae, du_l2]}
      - {table: Table 5, rows: [PID], metrics: [nrmse, iae, itae, du_l2]}
    how: "Nelder-Mead on sum log(ours/paper)^2 over the PID cells (python -m motorbench.calibration)"
  - name: PID gains
    keys: [controllers.PID.params.kp, controllers.PID.params.ki, controllers.PID.params.kd]
    variants: [forensic]
    shipped: "kp 0.1763, ki 4.050, kd 0.00715 (refit on the forensic plant)"
    kind: CALIBRATED
    cells:
      - {table: Table 3, rows: [PID], metrics: [nrmse, iae, itae, du_l2]}
      - {table: Table 4, rows: [PID], metrics: [nrmse, iae, itae, du_l2]}
      - {table: Table 5, rows: [PID], metrics: [nrmse, iae, itae, du_l2]}
    how: "the same fit on the forensic plant"
  - name: LQI reference feed-forward
    keys: [controllers.LQI.params.feedforward]
    variants: [calibrated, forensic]
    shipped: flat
    kind: INFERRED
    cells:
      - {table: Table 3, rows: [LQI], metrics: [nrmse, iae, itae, du_l2]}
      - {table: Table 4, rows: [LQI], metrics: [nrmse, iae, itae, du_l2]}
      - {table: Table 5, rows: [LQI], metrics: [nrmse, iae, itae, du_l2]}
    how: "the best fit of (45) as printed leaves cost 4.7 on the LQI cells, with the feed-forward 0.57"
  - name: LQI weights
    keys: [controllers.LQI.params.q_speed, controllers.LQI.params.q_current, controllers.LQI.params.q_integral]
    variants: [calibrated]
    shipped: "q_speed 0.3257, q_current 0.0174, q_integral 0.03312, r 1"
    kind: CALIBRATED
    cells:
      - {table: Table 3, rows: [LQI], metrics: [nrmse, iae, itae, du_l2]}
      - {table: Table 4, rows: [LQI], metrics: [nrmse, iae, itae, du_l2]}
      - {table: Table 5, rows: [LQI], metrics: [nrmse, iae, itae, du_l2]}
    how: "Nelder-Mead on the LQI cells, with the feed-forward"
  - name: LQI weights
    keys: [controllers.LQI.params.q_speed, controllers.LQI.params.q_current, controllers.LQI.params.q_integral]
    variants: [forensic]
    shipped: "q_speed 1.0016, q_current 0.00894, q_integral 0.8411, r 1 (refit on the forensic plant)"
    kind: CALIBRATED
    cells:
      - {table: Table 3, rows: [LQI], metrics: [nrmse, iae, itae, du_l2]}
      - {table: Table 4, rows: [LQI], metrics: [nrmse, iae, itae, du_l2]}
      - {table: Table 5, rows: [LQI], metrics: [nrmse, iae, itae, du_l2]}
    how: "the same fit on the forensic plant"
  - name: LQI weights
    keys: [controllers.LQI.params.q_speed, controllers.LQI.params.q_current, controllers.LQI.params.q_integral]
    variants: [paper-literal]
    shipped: "q_speed 0.2316, q_current 0.1330, q_integral 189, r 1 (fitted to (45) without feed-forward)"
    kind: CALIBRATED
    cells:
      - {table: Table 3, rows: [LQI], metrics: [nrmse, iae, itae, du_l2]}
      - {table: Table 4, rows: [LQI], metrics: [nrmse, iae, itae, du_l2]}
      - {table: Table 5, rows: [LQI], metrics: [nrmse, iae, itae, du_l2]}
    how: "Nelder-Mead on the LQI cells with (45) as printed"
  - name: Kalman qw_scale
    keys: [controllers.MPC_p.params.qw_scale, controllers.MPC_o.params.qw_scale]
    variants: [calibrated, forensic]
    shipped: "7e-10 (print: 1)"
    kind: CALIBRATED
    cells:
      - {table: Table 1, rows: ["0"], metrics: [rmse_tau, std_tau]}
    how: "sets Table 1's p = 0 row (STD equals RMSE to 1 % here, so it is not separate evidence)"
  - name: Kalman qw_steps[0]
    keys: ["controllers.MPC_p.params.qw_steps", "controllers.MPC_o.params.qw_steps"]
    variants: [calibrated, forensic]
    shipped: "0.3 (print: 1e-2)"
    kind: CALIBRATED
    cells:
      - {table: Table 1, rows: ["1"], metrics: [rmse_tau, std_tau]}
    how: "Qw of d_1 relative to d_0: sets Table 1's p = 1 row"
  - name: Kalman qw_steps[1]
    keys: ["controllers.MPC_p.params.qw_steps", "controllers.MPC_o.params.qw_steps"]
    variants: [calibrated, forensic]
    shipped: "1e-4 (print: 1e-2)"
    kind: CALIBRATED
    cells:
      - {table: Table 1, rows: ["2", "3", "4", "5"], metrics: [rmse_tau, std_tau]}
    how: "each further order 1e-4 x the one before: makes p >= 2 flat, the saturation Table 1 shows"
  - name: Kalman p0_scale
    keys: [controllers.MPC_p.params.p0_scale, controllers.MPC_o.params.p0_scale]
    variants: [calibrated, forensic]
    shipped: "1e-5 (print: 1)"
    kind: CALIBRATED
    cells:
      - {table: Table 1, rows: ["1"], metrics: [rmse_tau]}
      - {table: Table 4, rows: [MPC_p], metrics: [du_l2]}
      - {table: Table 5, rows: [MPC_p], metrics: [du_l2]}
    how: "the smallest decade keeping Table 1's p = 1 RMSE within 10 % (smaller P(0): smaller MPC_p ||du||2)"
  - name: Kalman reference_sampling_time
    keys: [controllers.MPC_p.params.reference_sampling_time, controllers.MPC_o.params.reference_sampling_time]
    variants: [calibrated, forensic]
    shipped: "0.01 s (print: per sample at every Ts)"
    kind: INFERRED
    cells:
      - {table: Table 5, rows: [MPC_p], metrics: [du_l2]}
    how: "the per-sample tuning carried to 1 ms as a continuous-time model; chosen with Case III's MPC_p ||du||2 in view"
  - name: input target u* of (28)
    keys: [controllers.MPC_p.params.ustar, controllers.MPC_o.params.ustar]
    variants: [calibrated, forensic]
    shipped: feedforward
    kind: CHOICE
    cells: []
    how: "the paper calls the controller offset-free; u* = 0 leaves a 0.05 % static offset"
  - name: MPC_o tuning
    keys: [controllers.MPC_o.params]
    variants: [calibrated, forensic, paper-literal]
    shipped: "MPC_p's Kalman tuning at order 0"
    kind: CHOICE
    cells: []
    how: "the paper gives no MPC_o tuning; its MPC_o cells are predictions of the MPC_p tuning"
  - name: Case I sampling time
    keys: [sampling_time]
    variants: [calibrated, forensic, paper-literal]
    shipped: "10 ms"
    kind: CHOICE
    cells: []
    how: "the paper gives Ts only for Cases II/III"
  - name: input limits
    keys: [input_limits]
    variants: [calibrated, forensic, paper-literal]
    shipped: "+-48 V"
    kind: CHOICE
    cells: []
    how: "the 48 V rating of the Maxon DC 218009; never reached in the calibrated runs"
  - name: tau_hat from xi_hat
    keys: [metrics.tau_hat]
    variants: [calibrated, forensic]
    shipped: first_order
    kind: CHOICE
    cells: []
    how: "exact discrete inversion of (17); the static map agrees to < 1 % at 10 ms"
  - name: Case I load instant
    keys: [load_torque.time_from]
    variants: [calibrated, forensic, paper-literal]
    shipped: "run_start (8 s after t = 0)"
    kind: CHOICE
    cells: []
    how: "'eight seconds after start the motion': 8 s or 9 s; refits of the baselines prefer 8 s slightly (docs/model.md)"
  - name: Kalman first step
    keys: [controllers.MPC_p.params.kalman_start, controllers.MPC_o.params.kalman_start]
    variants: [calibrated, forensic]
    shipped: "prior (paper-literal: posterior)"
    kind: CHOICE
    cells: []
    how: "P(0) as P(0|-1) with y(0) at k = 0, or x(0|0), P(0|0) with y(1) first; no cell changes by more than 8e-8"
  - name: load gain
    keys: [plant.parameters.load_gain]
    variants: [forensic]
    shipped: "3.246 (print: 1)"
    kind: DEVIATION
    cells:
      - {table: Table 3, rows: "*", metrics: [u_l2]}
      - {table: Table 4, rows: "*", metrics: [u_l2]}
      - {table: Table 3, rows: [PID], metrics: [iae]}
    how: "the ||u||2 gap between Cases I and II (two equations in level and load effect); the PID identity shows it fits"
  - name: reference level
    keys: ["reference.transitions[0].to"]
    variants: [forensic]
    shipped: "2.200 rad/s"
    kind: INFERRED
    cells:
      - {table: Table 3, rows: "*", metrics: [u_l2]}
      - {table: Table 4, rows: "*", metrics: [u_l2]}
      - {table: Table 5, rows: "*", metrics: [u_l2]}
    how: "solved with the load gain from the ||u||2 of Cases I-III"

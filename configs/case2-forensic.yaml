# yaml-language-server: $schema=scenario.schema.json
# Case II, FORENSIC variant: the calibrated case2.yaml plus the smallest named deviation from the print that
# reconciles the published baseline rows: the load torque acts on the output shaft with load_gain times the
# effect Table 2 implies (DEVIATION, fitted to the Case I / Case II ||u||2 gap, the one derivation that yields
# 3.246; the PID integral identity shows the PID row then fits), and on that plant refits of the PID gains, the LQI
# weights and the reference level (docs/reproduction.md). Not the paper's plant.
extends: case2.yaml
name: case2-forensic
variant: forensic
description: "FORENSIC DEVIATION: load_gain != 1 (see docs/reproduction.md)"
overrides:
  plant.parameters.load_gain: 3.246          # DEVIATION from eq. (2): fitted to ||u||2 of Cases I and II together
  reference.transitions[0].to: 2.200         # INFERRED with the deviation: ||u||2 of Cases II/III
  controllers.PID.params: {kp: 0.1763, ki: 4.050, kd: 0.00715}                 # CALIBRATED on the forensic plant
  controllers.LQI.params: {q_speed: 1.0016, q_current: 0.00894, q_integral: 0.8411, r: 1.0, feedforward: flat}   # CALIBRATED on the forensic plant

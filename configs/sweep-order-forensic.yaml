# yaml-language-server: $schema=scenario.schema.json
# Order sweep, FORENSIC variant: configs/sweep-order.yaml (Case III's signals at Ts = 1 ms, open loop) on the
# forensic plant (load_gain, DEVIATION from (2); see configs/case3-forensic.yaml and docs/reproduction.md).
extends: case3-forensic.yaml
name: sweep-order-forensic
description: "Order sweep on the FORENSIC DEVIATION plant (load_gain != 1)"
paper_table: Table 1
order_sweep:
  orders: [0, 1, 2, 3, 4, 5]
  controller: MPC_p
  signals: open_loop

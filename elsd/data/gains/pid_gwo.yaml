schema: els-gains/1
controller: pid
command_quantity: armature_voltage
gains:
  Kp:
    value: 0.026645962509667585
    unit: V/(N*m)
  Ki:
    value: 0.00043075509598409215
    unit: V/(N*m*s)
  Kd:
    value: 0.001443951371296039
    unit: V*s/(N*m)
period_s: 0.001
scenario: robust-margin
cost:
  metric: iae
  value: 41.029110074339904
plant_params_sha256: 096de7a8071a2c1c
seed: 1
method: gwo
package_version: 0.1.0
created_utc: '2026-12-24T14:49:14Z'
compensation: motion
observer: eso
observer_bandwidth_hz: 50.0
filter: none
reference_feedforward: 1.0
notes: bounds Kp=[0.0001, 25], Ki=[0.0001, 15], Kd=[0.0001, 10]; risk worst over 32
  runs; stable on 144 runs of the joint corners and Monte Carlo plants
robust:
  set: robust-margin
  risk: worst
  scenarios:
  - rated-sine-1hz
  - rated-sine-5hz
  - rated-sine-10hz
  - rated-chirp
  corners:
  - nominal
  - J_d x0.7
  - J_d x1.3
  - K_s x0.7
  - K_s x1.3
  - K_d x0.7
  - K_d x1.3
  - J_a x1.3
  k1_margin: 3.0
  executor: local

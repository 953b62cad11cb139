schema: els-gains/1
controller: stsmc
command_quantity: armature_voltage
gains:
  q:
    value: 17.945442198850674
    unit: 1/s
  Y1:
    value: 0.05011228725792345
    unit: V/(N*m/s)^0.5
  Y2:
    value: 0.058151211182187065
    unit: V/s
period_s: 0.001
scenario: robust-margin
cost:
  metric: iae
  value: 13.101934906872083
plant_params_sha256: 096de7a8071a2c1c
seed: 1
method: gwo
package_version: 0.1.0
created_utc: '2026-12-24T12:08:15Z'
compensation: motion
observer: eso
observer_bandwidth_hz: 50.0
filter: none
notes: bounds q=[0.0001, 1000], Y1=[0.0001, 15], Y2=[0.0001, 30]; risk worst over
  32 runs; stable on 144 runs of the joint corners and Monte Carlo plants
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

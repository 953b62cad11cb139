schema: els-gains/1
controller: pid
command_quantity: armature_voltage
gains:
  Kp:
    value: 0.4465866843534414
    unit: V/(N*m)
  Ki:
    value: 0.14107396545554554
    unit: V/(N*m*s)
  Kd:
    value: 0.0013969863542052242
    unit: V*s/(N*m)
period_s: 0.001
scenario: robust
cost:
  metric: iae
  value: 20.949976879141825
plant_params_sha256: 096de7a8071a2c1c
seed: 2
method: gwo
package_version: 0.1.0
created_utc: '2026-12-24T04:46:31Z'
compensation: motion
observer: eso
observer_bandwidth_hz: 50.0
filter: kalman
kalman:
  sensor_noise_nm: 0.01
  sensor_step_nm: 0.0153
  process_noise: 100000000.0
  rate_noise: 2500.0
notes: 'bounds Kp=[0.0001, 25], Ki=[0.0001, 15], Kd=[0.0001, 10]; risk worst over
  32 runs; tuned with filter kalman (docs/model.md section 21); cost re-evaluated
  2026-12-24 with the gains unchanged on the set''s scenarios after issue 19 (the
  ratings envelope''s amplitudes, the motor''s current limit, the power-normalised
  kappa): 35.8305 tuned -> 20.95'
robust:
  set: robust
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
  k1_margin: 2.0
  executor: local

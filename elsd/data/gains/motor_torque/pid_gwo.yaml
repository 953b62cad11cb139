schema: els-gains/1
controller: pid
command_quantity: motor_torque
gains:
  Kp:
    value: 4.096146620386069
    unit: N*m/(N*m)
  Ki:
    value: 0.5826940911482845
    unit: N*m/(N*m*s)
  Kd:
    value: 0.017613202303252123
    unit: N*m*s/(N*m)
period_s: 0.001
scenario: robust-1hz
cost:
  metric: iae
  value: 3.9139419865418317
plant_params_sha256: 096de7a8071a2c1c
seed: 2
method: gwo
package_version: 0.1.0
created_utc: '2026-12-23T23:27:48Z'
compensation: motion
observer: eso
observer_bandwidth_hz: 50.0
notes: 'bounds Kp=[0.002, 500], Ki=[0.002, 300], Kd=[0.002, 200]; risk worst over
  8 runs; cost re-evaluated 2026-12-24 with the gains unchanged on the set''s scenarios
  after issue 19 (the ratings envelope''s amplitudes, the motor''s current limit,
  the power-normalised kappa): 4.00172 tuned -> 3.91394'
robust:
  set: robust-1hz
  risk: worst
  scenarios:
  - rated-sine-1hz
  corners:
  - nominal
  - J_d x0.7
  - J_d x1.3
  - K_s x0.7
  - K_s x1.3
  - torque_gain x0.7
  - torque_gain x1.3
  - J_a x1.3
  k1_margin: 2.0
  executor: local

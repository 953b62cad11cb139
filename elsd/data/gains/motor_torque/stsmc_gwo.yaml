schema: els-gains/1
controller: stsmc
command_quantity: motor_torque
gains:
  q:
    value: 227.096132040437
    unit: 1/s
  Y1:
    value: 0.09759524695375453
    unit: N*m/(N*m/s)^0.5
  Y2:
    value: 22.674505168645133
    unit: N*m/s
period_s: 0.001
scenario: robust-1hz
cost:
  metric: iae
  value: 1.1936271265888705
plant_params_sha256: 096de7a8071a2c1c
seed: 1
method: gwo
package_version: 0.1.0
created_utc: '2026-12-23T23:28:02Z'
compensation: motion
observer: eso
observer_bandwidth_hz: 50.0
notes: 'bounds q=[0.0001, 1000], Y1=[0.002, 300], Y2=[0.002, 600]; risk worst over
  8 runs; cost re-evaluated 2026-12-24 with the gains unchanged on the set''s scenarios
  after issue 19 (the ratings envelope''s amplitudes, the motor''s current limit,
  the power-normalised kappa): 1.22816 tuned -> 1.19363'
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

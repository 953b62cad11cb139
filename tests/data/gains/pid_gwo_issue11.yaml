schema: els-gains/1
controller: pid
command_quantity: armature_voltage
gains:
  Kp:
    value: 0.06790391053407431
    unit: V/(N*m)
  Ki:
    value: 0.0003218279638076857
    unit: V/(N*m*s)
  Kd:
    value: 0.0016557731081439557
    unit: V*s/(N*m)
period_s: 0.001
scenario: robust
cost:
  metric: iae
  value: 67.37980749389213
plant_params_sha256: 096de7a8071a2c1c
seed: 2
method: gwo
package_version: 0.1.0
created_utc: '2026-12-16T16:18:37Z'
compensation: motion
observer: eso
observer_bandwidth_hz: 50.0
notes: 'bounds Kp=[0.0001, 25], Ki=[0.0001, 15], Kd=[0.0001, 10]; risk worst over
  32 runs; cost re-evaluated 2026-12-24 with the gains unchanged on the set''s scenarios
  after issue 19 (the ratings envelope''s amplitudes, the motor''s current limit,
  the power-normalised kappa): 219.776 tuned -> 67.3798'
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

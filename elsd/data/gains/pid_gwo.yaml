schema: els-gains/1
controller: pid
gains:
  Kp:
    value: 0.004287728730931454
    unit: V/(N*m)
  Ki:
    value: 0.0001438802823430094
    unit: V/(N*m*s)
  Kd:
    value: 0.0011185563075667745
    unit: V*s/(N*m)
period_s: 0.001
scenario: robust
cost:
  metric: iae
  value: 271.59262466502605
plant_params_sha256: 9954ac30301114ce
seed: 1
method: gwo
package_version: 0.1.0
created_utc: '2026-12-16T16:08:06Z'
compensation: motion
observer: eso
observer_bandwidth_hz: 50.0
notes: bounds Kp=[0.0001, 25], Ki=[0.0001, 15], Kd=[0.0001, 10]; risk worst over 32
  runs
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

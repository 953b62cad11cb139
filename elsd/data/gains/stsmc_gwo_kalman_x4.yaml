schema: els-gains/1
controller: stsmc
command_quantity: armature_voltage
gains:
  q:
    value: 144.98193340389983
    unit: 1/s
  Y1:
    value: 0.031866056426841184
    unit: V/(N*m/s)^0.5
  Y2:
    value: 0.026422644920554746
    unit: V/s
period_s: 0.001
scenario: robust
cost:
  metric: iae
  value: 6.16428913314935
plant_params_sha256: 096de7a8071a2c1c
seed: 1
method: manual
package_version: 0.1.0
created_utc: '2026-12-16T16:00:52Z'
compensation: motion
observer: eso
observer_bandwidth_hz: 50.0
filter: kalman
kalman:
  sensor_noise_nm: 0.04
  sensor_step_nm: 0.0153
  process_noise: 150000000.0
  rate_noise: 3500.0
notes: 'the gains of the issue-11 robust GWO tune with filter svf (stsmc_gwo.yaml up
  to b096580, tests/data/gains/stsmc_gwo_issue11.yaml; cost 14.3151), not retuned; the filter designed for a sensor with 4x the emulator''s noise (sensor_noise_nm
  0.04), process and rate noise by the sweep of docs/model.md section 21 (tests/bench/bench_kalman.py
  --gains stsmc_gwo --rates ... --rate-noise ...); cost: the same set''s worst IAE
  with this filter; cost re-evaluated 2026-12-24 with the gains unchanged on the set''s
  scenarios after issue 19 (the ratings envelope''s amplitudes, the motor''s current
  limit, the power-normalised kappa): 13.0401 tuned -> 6.16429'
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

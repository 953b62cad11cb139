schema: els-gains/1
controller: pid
command_quantity: armature_voltage
gains:
  Kp:
    value: 0.21246775514131197
    unit: V/(N*m)
  Ki:
    value: 0.06667006035026357
    unit: V/(N*m*s)
  Kd:
    value: 0.0006904086283931555
    unit: V*s/(N*m)
period_s: 0.001
scenario: robust
cost:
  metric: iae
  value: 58.84846083427561
plant_params_sha256: 096de7a8071a2c1c
seed: 2
method: gwo
package_version: 0.1.0
created_utc: '2026-12-24T05:11:00Z'
compensation: motion
observer: eso
observer_bandwidth_hz: 50.0
filter: kalman
kalman:
  sensor_noise_nm: 0.04
  sensor_step_nm: 0.0153
  process_noise: 1000000.0
  rate_noise: 2500.0
notes: 'bounds Kp=[0.01, 1], Ki=[0.0001, 1], Kd=[0.0001, 0.01]; tuned with filter
  kalman designed for a sensor with 4x the emulator''s noise (sensor_noise_nm 0.04);
  GWO 20 agents x 20 iterations, seed 2, on the robust set''s worst IAE (risk worst
  over 32 runs, K1 margin 2) times 1 + 10 x the sum over the rated 1/5/10 Hz sines
  at the x4 sensor of the excess of the command''s content above 50 Hz over half the
  svf file''s and of the IAE over the svf file''s (tests/bench/bench_kalman.py --tune-hf,
  docs/model.md section 21); cost: the set''s worst IAE alone; cost re-evaluated 2026-12-24
  with the gains unchanged on the set''s scenarios after issue 19 (the ratings envelope''s
  amplitudes, the motor''s current limit, the power-normalised kappa): 171.038 tuned
  -> 58.8485'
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

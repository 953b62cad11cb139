schema: els-gains/1
controller: stsmc
command_quantity: armature_voltage
gains:
  q:
    value: 40.42012643006499
    unit: 1/s
  Y1:
    value: 0.05155988520647182
    unit: V/(N*m/s)^0.5
  Y2:
    value: 0.002113215242573693
    unit: V/s
period_s: 0.001
scenario: robust
cost:
  metric: iae
  value: 10.184152200785014
plant_params_sha256: 096de7a8071a2c1c
seed: 1
method: gwo
package_version: 0.1.0
created_utc: '2026-12-24T11:31:58Z'
compensation: motion
observer: eso
observer_bandwidth_hz: 50.0
filter: none
notes: 'bounds q=[0.0001, 1000], Y1=[0.0001, 15], Y2=[0.0001, 30]; risk worst over
  32 runs; issue 19 MARGIN re-tune: filter none, boundary layer 0 N*m/s, K1 margin
  2.7 held on every rated scenario (10 s), 20 agents x 20 iterations, 225 s; the same
  gains with boundary_layer_nm_s 1000 (not re-tuned)'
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
  k1_margin: 2.7
  executor: local
boundary_layer_nm_s: 1000.0

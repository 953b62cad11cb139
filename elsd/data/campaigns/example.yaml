# Example campaign (docs/campaigns.md): the three shipped gain files on the rated 1, 5 and 10 Hz
# sines, with one and two periods of transport delay, on 16 plants drawn around the parameter
# file's values (names and units as in plant_emulator/data/els_params.yaml).
# elsd campaign elsd/data/campaigns/example.yaml --out campaign-example   (288 runs, a few seconds)
schema: els-campaign/1
period_s: 0.001
controllers:
  - shipped: stsmc_gwo
  - shipped: pid_gwo
  - shipped: pid_zn
scenarios: [rated-sine-1hz, rated-sine-5hz, rated-sine-10hz]
delay_periods: [1, 2]
plant:
  monte_carlo:
    samples: 16
    seed: 2026
    parameters:
      J_d: {distribution: uniform, low: 0.0024521, high: 0.0045539}     # kg*m^2, +-30 %
      K_s: {distribution: uniform, low: 700.0, high: 1300.0}            # N*m/rad, +-30 %
      K_d: {distribution: normal, mean: 20.0, std: 2.0}                 # N*m/V, 10 % std
      F_c: {distribution: uniform, low: 1.9, high: 3.0}                 # N*m, Coulomb friction with temperature (<= F_s)
      sigma1: {distribution: log-normal, median: 2.5, sigma: 0.2}       # N*m*s/rad, bristle damping

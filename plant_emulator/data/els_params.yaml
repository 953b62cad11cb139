# ELS plant parameter set. Every value is SI; `source` gives the thesis value and unit
# it was converted from (Tables 3.1-3.3). Edit a copy and pass it with --params.
schema: els-params/1
loading_motor:
  J_d:   {value: 0.003503,  unit: kg*m^2,      source: "0.003503 kg.m^2 (Table 3.2)"}
  # 0.413 N.m/krpm = 0.413 / (1000 * 2*pi/60) N.m.s/rad
  B_d:   {value: 3.9439e-3, unit: N*m*s/rad,   source: "0.413 N.m/krpm (Table 3.2)"}
  K_d:   {value: 20.0,      unit: N*m/V,       source: "drive constant 20 (Table 3.2)"}
  U_d_max: {value: 150.0,   unit: V,           source: "nominal voltage 150 V (Table 3.2)"}
  speed_max: {value: 1500.0, unit: rad/s,      source: "nominal speed 1500 rad/s (Table 3.2)"}
  # the motor's continuous torque: a sustained profile's RMS motor torque stays within it (docs/model.md §6)
  T_m_nominal: {value: 100.0, unit: N*m,       source: "nominal torque 100 N.m (Table 3.2)"}
  # the I2t monitor's time constant (docs/model.md section 15): the winding's, the shortest of the
  # motor's thermal paths, so the monitor trips no later than the winding overheats
  thermal_tau_s: {value: 20.0, unit: s,        source: "ours: a servo drive's default winding thermal time constant, 20 s (Beckhoff AX8000 object 32C8:02, 'take Time constant i2T' of the motor's data sheet); the thesis gives none"}
reducer:
  N:     {value: 35.0,      unit: "1",         source: "reducer ratio 35 (section 3.6.1)"}
torque_sensor:
  K_s:   {value: 1000.0,    unit: N*m/rad,     source: "torque meter constant 1000 N.m/rad (section 3.6.1)"}
  T_rated: {value: 100.0,   unit: N*m,         source: "loading nominal torque 100 N.m (Table 3.2)"}
actuator:
  J_a:   {value: 0.04,      unit: kg*m^2,      source: "0.04 kg.m^2 (Table 3.1)"}
  B_a:   {value: 0.244,     unit: N*m*s/rad,   source: "0.244 N.m/rad/s (Table 3.1)"}
  K_a:   {value: 10.0,      unit: N*m/V,       source: "drive constant 10 (Table 3.1)"}
  U_a_max: {value: 28.0,    unit: V,           source: "nominal voltage 28 V (Table 3.1)"}
  # Position PID of the tested actuator (not given by the thesis; see docs/model.md)
  Kp:    {value: 60.0,       unit: V/rad,       source: "ours, docs/model.md"}
  Ki:    {value: 200.0,     unit: V/(rad*s),   source: "ours, docs/model.md"}
  Kd:    {value: 8.0,       unit: V*s/rad,     source: "ours, docs/model.md"}
friction:   # LuGre on the loading-motor shaft, velocity = motor shaft speed
  sigma0: {value: 260.0,    unit: N*m/rad,     source: "delta0 260 Nm/rad (Table 3.3)"}
  sigma1: {value: 2.5,      unit: N*m*s/rad,   source: "delta1 2.5 Nm-s/rad (Table 3.3)"}
  sigma2: {value: 0.022,    unit: N*m*s/rad,   source: "delta2 0.022 Nm-s/rad (Table 3.3)"}
  F_c:   {value: 2.7,       unit: N*m,         source: "Fc 2.7 Nm (Table 3.3)"}
  F_s:   {value: 3.0,       unit: N*m,         source: "Fs 3 Nm (Table 3.3)"}
  V_s:   {value: 0.001,     unit: rad/s,       source: "Vs 0.001 rad/s (Table 3.3)"}
disturbance:   # unknown disturbance torque, referred to the reducer output
  rms:   {value: 0.5,       unit: N*m,         source: "ours: order 1 N.m peak (thesis Table 5.1: 0.78 N.m)"}
  f_low: {value: 0.2,       unit: Hz,          source: "ours"}
  f_high: {value: 20.0,     unit: Hz,          source: "ours"}
  seed:  {value: 7,         unit: "1",         source: "ours"}
current_drive:   # a CiA 402 drive in cyclic synchronous torque mode (docs/model.md, "Torque input")
  bandwidth: {value: 1000.0, unit: Hz,         source: "ours: current-loop bandwidth of a typical servo drive, 1 kHz, as a first-order lag"}
  # the loading motor's peak torque, the current limit of both drives (docs/model.md sections 15,
  # 16): the CiA 402 drive's torque target and the DBC drive's K_d U_d are clamped to it (the DBC
  # drive's command limit is min(U_d_max, T_m_peak_nm / K_d) = 17.5 V); 3.5 x the 100 N.m nominal,
  # chosen so that the rated 10 Hz sine (313.5 N.m of motor torque) and the chirp fit under it
  T_m_peak_nm: {value: 350.0, unit: N*m,       source: "ours: 350 % of the loading motor's nominal torque 100 N.m (Table 3.2); the emulated CST drive's 0x6072 = 3500 of 0x6076 = 100000 mN.m"}

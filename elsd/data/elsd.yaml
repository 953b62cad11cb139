# elsd control daemon configuration (schema elsd-config/1). Every field is optional in a user's
# file; what it leaves out takes the value shown here. Copy this file and pass it with
#   elsd run --config FILE
# Input files (gain_file, plant_params) are relative to this file's folder, output paths
# (output_dir, control_socket) to the working directory.
schema: elsd-config/1

bus:
  interface: unix          # any python-can interface: unix (loopback hub, python -m elsd.bus.hub)
                           # | socketcan | remote | virtual | ...
  channel: "@els"          # unix: @name (abstract socket) or a socket path; socketcan: vcan0, can0;
                           # remote: ws://127.0.0.1:54701/
  bitrate: 1000000         # bit/s of the physical bus, recorded in summary.json; the interface
                           # itself is set up outside the daemon (ip link, systemd-networkd: deploy/)

period_s: 0.001            # control period, s: 0.0002 (5 kHz) .. 0.005 (200 Hz)

realtime:
  priority: 50             # SCHED_FIFO priority of the loop thread (1..99), null: normal scheduling
  cpu: null                # pin the loop thread to this CPU (one the process may run on), null: any
  lock_memory: true        # mlockall: no page faults in the loop
  spin_s: 0.00015          # busy-wait this long before each deadline (< period_s)
  answer_wait_fraction: 0.5  # poll for the answers to SYNC up to this fraction of the period
  answer_wait: block       # block: sleep on the bus between answers | spin: poll without sleeping
                           # (give the loop a CPU of its own, realtime.cpu, before choosing spin)
  time_scale: 1.0          # slow motion for emulated benches too slow for real time (1..20):
                           # wall s per control s; refused unless the bus is vcan*, unix or virtual
  cpu_latency_us: 0        # PM QoS (/dev/cpu_dma_latency) while running: idle CPUs must wake within
                           # this many us; 0: they poll instead of halting; null: no request

controller:
  type: stsmc              # stsmc | pid
  gain_file: null          # els-gains/1 file; null: shipped stsmc_gwo.yaml or pid_gwo.yaml
  compensation: null       # none | motion (feed-forward of the actuator's motion, from ACT_FB and
                           # the profile); null: as the gain file says (absent there: none)
  observer: null           # none | eso (extended-state observer of what is left); null: gain file's
  observer_bandwidth_hz: null  # eso bandwidth, 0.1 Hz .. 0.2 / period_s; null: gain file's or 50 Hz
  allow_other_plant: false # true: run a gain file tuned on another plant than plant_params (its
                           # plant_params_sha256 differs). Its period_s must be 0.5..5 x period_s
                           # and its observer bandwidth <= 0.2 / period_s either way

plant_params: null         # els-params/1 file (K1..K3, U_d_max, T_rated); null: built-in

limits:
  torque_margin: 1.5       # fault when |T| > T_rated x margin (T_rated from plant_params), N.m
                           # |U_d| is limited to the motor's current limit from plant_params,
                           # min(U_d_max, T_m_peak_nm / K_d) = 17.5 V; the I2t of the motor torque
                           # commanded faults past T_m_nominal (thermal_tau_s): docs/model.md §15

supervisor:
  torque_timeout_periods: 3  # fault after this many periods without a valid TORQUE frame
  ramp_down_s: 0.05          # stop and fault: ramp U_d to zero over this time, then disable

telemetry:
  rrd: true                # record to <run dir>/telemetry.rrd (rerun); false: no telemetry at all
  spawn: false             # also start a local rerun viewer (needs rrd: true)
  connect: null            # or stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy
  optional: false          # true: a lost telemetry (recorder died, rows dropped) is logged and in
                           # summary.json, but exits 0, not 3 (records incomplete); needs rrd: true.
                           # The CAN log is never optional.

output_dir: runs           # each `elsd run` writes into output_dir/elsd-<UTC time>/ unless --out
control_socket: null       # operator socket; null: <run dir>/elsd.sock
can_log: true              # candump -L log of every frame sent and received: <run dir>/can.log

drive:
  protocol: dbc            # the loading drive: dbc (elsd/data/els.dbc, U_d commanded) | cia402 (a
                           # CANopen CiA 402 drive in cyclic synchronous torque, T_m commanded;
                           # docs/protocol.md section 9). The rest is the cia402 drive's (checked,
                           # unused with dbc):
  node_id: 5               # the drive's CANopen node id, 2..127 (1 is the daemon's own)
  eds: null                # the drive's EDS/DCF; null: the emulated drive's (elsd/data/cia402_drive.eds)
  identity: null           # {vendor_id: 0x..., product_code: 0x...} checked against 0x1018; null: not
  heartbeat_timeout_s: 0.5 # the drive's heartbeat (0x1017 = 100 ms) missing this long: FAULT
  tpdo_timeout_periods: 3  # TPDO1 (statusword) missing this many periods: FAULT
  transition_timeout_s: 0.1  # each CiA 402 state-machine transition must be made within this
  sdo_timeout_s: 0.5       # each SDO request of the start-up must be answered within this
  # What stands in for an optional object the drive's EDS lacks (docs/protocol.md section 9,
  # "The start-up"); each is used only where the object is absent, and the start-up report
  # (elsd.log, summary.json drive.cia402.startup) says what came from where:
  rated_torque_nm: null    # the motor's rated torque, N*m: stands in for 0x6076 where the EDS lacks
                           # it (refused at load if both are missing: torque units rest on it);
                           # where the drive has 0x6076, written if it reads 0 (uncommissioned),
                           # refused if it reads another value (another motor's data set)
  max_torque_nm: null      # the torque limit, N*m (the motor's peak): written to 0x6072 where the
                           # drive has it writable, the limit where the EDS lacks it; null: the
                           # drive's own 0x6072, or 1.0 x rated without one
  velocity_unit: null      # 0x60A9 absent: 0x606C's unit, increments_per_s | rpm | rad_per_s |
                           # rev_per_s; null: increments/s where the resolution is known, else
                           # the drive's speed is not used (the actuator's speed path is)
  encoder_increments_per_rev: null  # 0x608F absent: increments per motor revolution
  sync_window_us: null     # 0x1007, us; null: 0.8 x period_s. Refused at load when one period's
                           # frames up to RPDO1 (worst-case stuffing at bus.bitrate) do not fit
  heartbeat_consumer_ms: 500  # 0x1016 sub 1: the drive faults without the master's heartbeat
                           # this long (the master sends it every 100 ms, or a quarter of this)

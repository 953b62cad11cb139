"""`InstantBench`: a DBC bench at the frame level that answers every SYNC at once, and
`instant_loop`, a ControlLoop on it (the stsmc_gwo controller) with a run of a flat profile
queued. The loop's own work with no bus, no codec and no plant: the lifecycle unit tests and
the loop-step benchmark drive it."""
from __future__ import annotations

from elsd.control import Controller
from elsd.daemon.loop import ControlLoop, Profile, Request, RunRecord
from elsd.daemon.state import DRIVE_DISABLED, DRIVE_ENABLED, Limits, State
from elsd.gains import default_gain_path, load_gain_file
from elsd.rt import LoopStats
from plant_emulator.params import load_params


class InstantBench:
    """Answers every SYNC at once: no torque, the drive in the state the SYNC asks for (it
    enables only while the daemon's HEARTBEAT says RUNNING, as els.dbc requires), an ideal
    actuator. record: keep every SYNC in `syncs` (cycle, U_d, enable, reset); off, the bench
    allocates nothing per period."""

    def __init__(self, record: bool = False):
        self.theta, self.answered, self.enabled, self.heartbeat_state = 0.0, -1, False, 0
        self.syncs: list[tuple[int, float, bool, bool]] | None = [] if record else None

    def sync(self, cycle, u_d_v, enable, reset):
        if self.syncs is not None:
            self.syncs.append((cycle, u_d_v, enable, reset))
        self.answered = cycle
        self.enabled = enable and (self.enabled or self.heartbeat_state == State.RUNNING)

    def prepare_sync(self, cycle, u_d_v, enable, reset):
        pass                                    # (recording it would allocate)

    def actuator_command(self, cycle, theta_ref_rad, omega_ref_rad_s, enable):
        if enable:
            self.theta = theta_ref_rad

    def heartbeat(self, state):
        self.heartbeat_state = state

    def estop(self, reason):
        pass

    def frame_counts(self):
        return {"sent": {"SYNC": len(self.syncs or ())}}

    def read(self, m, cycle, wait_until_ns):
        if self.answered == cycle:
            m.torque_nm, m.torque_cycle = 0.0, cycle
            m.drive_state, m.drive_cycle = (DRIVE_ENABLED if self.enabled else DRIVE_DISABLED), cycle
            m.theta_a_rad, m.omega_a_rad_s, m.act_cycle = self.theta, 0.0, cycle
        return 0


def instant_loop(bench: InstantBench, samples: int) -> tuple[ControlLoop, RunRecord]:
    """A ControlLoop (stsmc_gwo, 1 ms, T limit 150 N*m) on `bench` with a start request for a
    run of `samples` flat samples queued."""
    params = load_params()
    ctrl = Controller("stsmc", load_gain_file(default_gain_path("stsmc_gwo")).gains, params.loading_model(),
                      params.U_d_max, 1e-3)
    loop = ControlLoop(bench, ctrl, Limits(150.0, params.U_d_max, 3), 1e-3, 0.01, 0.5, "gains.yaml", params.N)
    zeros = [0.0] * samples
    run = RunRecord(Profile("flat", zeros, zeros, zeros, zeros, zeros), LoopStats(1e-3), LoopStats(1e-3), [])
    loop.commands.append(Request("start", run))
    return loop, run

"""Named test scenarios (the daemon's test profiles) and their sampled signals at the control
period, in the one signal layout (SIG_*) the offline engine and the daemon both read.

Two sets (docs/model.md, "Scenarios"):
- `thesis-*`: the thesis' protocol, theta_ref = 50 sin(2 pi f t) rad, C = 2 N.m/rad, no input
  limits. Idealized: it is far beyond the hardware's ratings.
- `rated-*`: the same protocol scaled so every rating holds with the limits on:
  C = 200 N.m/rad (T_ref amplitude 100 N.m = rated torque at 0.5 rad), and theta_ref's amplitude
  the ratings envelope's at the sine's frequency (envelope_amplitude, docs/model.md section 6):
  0.5 rad, less where the motor's speed, RMS torque (its continuous rating) or peak torque or the
  actuator's voltage would pass 0.9 x its rating (from 6.62 Hz the RMS torque: 0.219 rad at
  10 Hz). The sines fade in over RATED_RAMP_S: a sine starting at full speed is a speed step the
  loop answers with start-up peaks past the 1800 rad/s overspeed trip.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from elsd.reference import (
    RATE_STEP_S, BandLimitedRandom, Chirp, Hold, LinearLoad, LoadCalculator, Sine, SineLinearLoad, Step,
    Triple, linear_load_torque,
)

# rows of the signal matrix the engines and the daemon's profiles consume. SIG_LOAD_K, SIG_LOAD_C
# (issue 21, live loading): the loop's torque reference at t_k is
#   t_ref = sig[SIG_T_REF, k] + sig[SIG_LOAD_K, k] theta_a(t_k) + sig[SIG_LOAD_C, k] omega_a(t_k)
# with the actuator's measured angle and speed (ACT_FB), and its T_ref' is sig[SIG_DT_REF, k] +
# sig[SIG_LOAD_K, k] (omega_a(t_k) - sig[SIG_OMEGA_REF, k]); both rows are zero but in a
# live-loaded scenario (Scenario.live_load), where they hold the LinearLoad's c1 and c2 and
# SIG_T_REF its c0.
(SIG_THETA_REF, SIG_OMEGA_REF, SIG_T_REF, SIG_DT_REF, SIG_DDT_REF, SIG_T_DIST, SIG_NOISE,
 SIG_LOAD_K, SIG_LOAD_C) = range(9)
N_SIG = 9
# the rows Scenario.rows gives (and a daemon profile carries): the references and the load's
PROFILE_ROWS = (SIG_THETA_REF, SIG_OMEGA_REF, SIG_T_REF, SIG_DT_REF, SIG_DDT_REF, SIG_LOAD_K, SIG_LOAD_C)

# The plant effects a scenario switches on, as the bit mask the numba kernels take
# (plant_emulator/model.py reads the same bits).
LIMITS = 1      # clip the loading command (U_d or T_m) and U_a to their limits
FRICTION = 2    # LuGre friction on the motor shaft
ALL_EFFECTS = LIMITS | FRICTION
# Not an effect but the drive: the loading command is a motor-torque target its current loop
# follows (a CiA 402 CST drive) instead of an armature voltage. The engines and the emulator OR
# it into a scenario's flags for a torque drive.
TORQUE_INPUT = 4


def plant_disturbance(params) -> BandLimitedRandom:
    """The unknown disturbance torque of a parameter set (its `disturbance` group: rms, f_low,
    f_high, seed; `params` is a plant_emulator PlantParams): the one the offline engine samples
    and the emulator applies."""
    return BandLimitedRandom(params.rms, params.f_low, params.f_high, int(params.seed))


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    actuator: object                      # angle reference generator (rad)
    torque: object                        # LoadCalculator, or a torque generator (N.m)
    limits: bool
    duration_s: float = 10.0
    friction: bool = True
    disturbance: bool = False
    loading_enabled: bool = True          # False: U_d = 0, the open-loop extra-torque protocol
    torque_noise_nm: float = 0.0          # white sensor noise (std) added to the measured torque
    noise_seed: int = 1
    # The torque sensor's quantization step (N.m; 0: none): the controller sees
    # round((T + noise) / step) * step, as the emulator's sensor sends it. noise_first_sample:
    # the index in the seeded noise sequence of this scenario's sample 0 (torque_sensor_noise).
    torque_resolution_nm: float = 0.0
    noise_first_sample: int = 0
    tags: tuple[str, ...] = field(default=())
    # Live loading (issue 21, docs/model.md section 20): the torque object is a LinearLoad
    # (T = c0 + c1 theta_a + c2 omega_a) applied each period to the actuator's measured angle and
    # speed instead of its command: SIG_T_REF = c0, SIG_LOAD_K = c1, SIG_LOAD_C = c2.
    live_load: bool = False

    def __post_init__(self):
        if self.live_load and not isinstance(self.torque, LinearLoad):
            raise ValueError(f"scenario {self.name!r}: live_load needs a LinearLoad torque (an object "
                             f"with coefficients(t)), got {type(self.torque).__name__}")

    @property
    def flags(self) -> int:
        return (LIMITS if self.limits else 0) | (FRICTION if self.friction else 0)

    def with_(self, **changes) -> "Scenario":
        return replace(self, **changes)

    def samples(self, dt: float) -> int:
        """How many samples the scenario has at period dt (t_k = k dt, k < n)."""
        return int(round(self.duration_s / dt))

    def references(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """The reference rows at the times t: theta_ref, omega_ref, T_ref, T_ref', T_ref''
        (the rows SIG_THETA_REF .. SIG_DDT_REF). Each sample depends on its own t alone for
        every generator but a CsvProfile (differentiated on the grid), so the daemon builds a
        long profile in blocks of t (elsd/daemon/profile.py). Live loaded: T_ref is c0 alone
        (the rest is the loop's, from the measured angle: `rows`)."""
        return self.rows(t)[:5]

    def rows(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """The rows PROFILE_ROWS at the times t: `references` and the live load's c1, c2 (zero
        unless live_load). A LinearLoad's T_ref', T_ref'' are those of the command-mode torque
        c0 + c1 theta_ref + c2 omega_ref in both modes; live, the loop adds c1 (omega_a - omega_ref)
        to T_ref' (elsd.sim.engine.live_dt_ref; docs/model.md section 20)."""
        angle = self.actuator.sample(t)
        tq = self.torque
        if isinstance(tq, LoadCalculator) and not self.live_load:
            tr = tq.torque(angle)
        elif isinstance(tq, LinearLoad):
            c0, c1, c2 = tq.coefficients(t)
            jerk = None
            if np.any(c2 != 0.0):       # c2 omega_ref's second derivative needs omega_ref''
                h = RATE_STEP_S
                jerk = (self.actuator.sample(t + h)[2] - self.actuator.sample(t - h)[2]) / (2.0 * h)
            tr = linear_load_torque(tq, t, angle, jerk)
            if self.live_load:
                return angle[0], angle[1], c0, tr[1], tr[2], c1, c2
        else:
            tr = tq.sample(t)
        zero = np.zeros(np.shape(t))
        return angle[0], angle[1], *tr, zero, zero.copy()

    def signals(self, dt: float, params) -> np.ndarray:
        """Sampled inputs, shape (N_SIG, n): references, disturbance, noise, the live load's
        rows at t_k = k dt; `params`: the PlantParams whose disturbance is sampled."""
        n = self.samples(dt)
        t = np.arange(n) * dt
        sig = np.zeros((N_SIG, n))
        for row, values in zip(PROFILE_ROWS, self.rows(t)):
            sig[row] = values
        if self.disturbance:
            sig[SIG_T_DIST] = plant_disturbance(params).sample(t)[0]
        if self.torque_noise_nm > 0.0:
            sig[SIG_NOISE] = torque_sensor_noise(self.torque_noise_nm, self.noise_seed,
                                                 self.noise_first_sample, n)
        return sig


def torque_sensor_noise(std_nm: float, seed: int, first: int, n: int) -> np.ndarray:
    """Samples first .. first + n - 1 of the torque sensor's white noise: one seeded sequence,
    sample i = the i-th normal draw of numpy's default_rng(seed). The emulator's sensor draws
    sample i at its i-th period (plant_emulator/node.py TorqueSensor), so a lock-step run and the
    offline engine see the same noise; drawing them one at a time, in blocks or at once gives
    the same numbers (numpy's Generator keeps no cached draw)."""
    rng = np.random.default_rng(seed)
    if first:
        rng.standard_normal(first)
    return rng.normal(0.0, std_nm, n)


THESIS_AMPLITUDE_RAD, THESIS_C = 50.0, 2.0
RATED_AMPLITUDE_RAD, RATED_C = 0.5, 200.0
RATED_RAMP_S = 0.5      # raised-cosine fade-in of the rated sines' amplitude


def _build() -> dict[str, Scenario]:
    out: dict[str, Scenario] = {}
    for f in (1, 5, 10):
        a = envelope_amplitude(SHIPPED_RATINGS, f)
        out[f"thesis-sine-{f}hz"] = Scenario(
            f"thesis-sine-{f}hz", f"thesis protocol: theta_ref = 50 sin(2 pi {f} t) rad, C = 2, no limits",
            Sine(THESIS_AMPLITUDE_RAD, f), LoadCalculator(THESIS_C), limits=False, tags=("thesis",))
        out[f"rated-sine-{f}hz"] = Scenario(
            f"rated-sine-{f}hz",
            f"within ratings: theta_ref = {a:.4g} sin(2 pi {f} t) rad (the envelope's amplitude) faded in "
            f"over {RATED_RAMP_S:g} s, C = 200 N.m/rad, limits on",
            Sine(a, f, ramp_s=RATED_RAMP_S), LoadCalculator(RATED_C), limits=True,
            tags=("rated",))
        out[f"thesis-extra-{f}hz"] = out[f"thesis-sine-{f}hz"].with_(
            name=f"thesis-extra-{f}hz", loading_enabled=False, disturbance=True,
            description=f"open loop, U_d = 0, T_ref = 0, actuator follows 50 sin(2 pi {f} t) rad")
        out[f"rated-extra-{f}hz"] = out[f"rated-sine-{f}hz"].with_(
            name=f"rated-extra-{f}hz", loading_enabled=False, disturbance=True, limits=False,
            description=f"open loop, U_d = 0, T_ref = 0, actuator follows {a:.4g} sin(2 pi {f} t) rad "
                        f"(rated-sine-{f}hz's motion) faded in over {RATED_RAMP_S:g} s")
    out["thesis-step"] = Scenario("thesis-step", "100 N.m torque step at t = 0, actuator held, no limits",
                                  Hold(), Step(100.0), limits=False, duration_s=3.0, tags=("thesis",))
    out["rated-step"] = out["thesis-step"].with_(name="rated-step", limits=True, tags=("rated",),
                                                 description="100 N.m torque step, actuator held, limits on")
    out["rated-random"] = Scenario(
        "rated-random", "band-limited random theta_ref (0.25 rad rms, 0.1-3 Hz, seed 3), C = 200, limits on",
        BandLimitedRandom(0.25, 0.1, 3.0, seed=3), LoadCalculator(RATED_C), limits=True, tags=("rated",))
    out["thesis-random"] = Scenario(
        "thesis-random", "band-limited random theta_ref (25 rad rms, 0.1-3 Hz, seed 3), C = 2, no limits",
        BandLimitedRandom(25.0, 0.1, 3.0, seed=3), LoadCalculator(THESIS_C), limits=False, tags=("thesis",))
    chirp = EnvelopeChirp(*RATED_CHIRP_HZ, RATED_CHIRP_S, SHIPPED_RATINGS)
    top = chirp.amplitude(RATED_CHIRP_HZ[1])[0]
    out["rated-chirp"] = Scenario(
        "rated-chirp", f"chirp {RATED_CHIRP_HZ[0]:g} -> {RATED_CHIRP_HZ[1]:g} Hz over {RATED_CHIRP_S:g} s, "
                       f"amplitude the envelope's at the instantaneous frequency (a smooth minimum: "
                       f"{RATED_AMPLITUDE_RAD:g} rad up to ~{full_amplitude_limit_hz(SHIPPED_RATINGS):.1f} Hz, "
                       f"{top:.3g} rad at {RATED_CHIRP_HZ[1]:g} Hz), C = 200, limits on",
        chirp, LoadCalculator(RATED_C), limits=True,
        tags=("rated",))
    return out


RATED_CHIRP_HZ, RATED_CHIRP_S = (0.5, 10.0), 10.0


def speed_limited_amplitude(params, f_hz: float, c_nm_per_rad: float = RATED_C) -> float:
    """The largest actuator amplitude a sine of f_hz may have on the PlantParams `params` under
    gradient loading C with the motor within its speed rating: tracking T = C theta_a, the motor turns at
    N (w_a + T'/K_s) = N w_a (1 + C/K_s), so N A 2 pi f (1 + C/K_s) <= speed_max
    (docs/model.md section 6)."""
    return params.speed_max / (params.N * 2.0 * np.pi * f_hz * (1.0 + c_nm_per_rad / params.K_s))


def rated_sine(f_hz: float, amplitude_rad: float | None, duration_s: float) -> Scenario:
    """The rated protocol at any frequency and amplitude (None: the envelope's of the shipped
    parameter file, envelope_amplitude): gradient loading C = 200 N.m/rad, the sine faded in over
    RATED_RAMP_S, limits on (the bandwidth experiment's step)."""
    if amplitude_rad is None:
        amplitude_rad = envelope_amplitude(SHIPPED_RATINGS, f_hz)
    return Scenario(
        f"rated-sine-{f_hz:g}hz-{amplitude_rad:.3g}rad",
        f"theta_ref = {amplitude_rad:.3g} sin(2 pi {f_hz:g} t) rad faded in over {RATED_RAMP_S:g} s, "
        f"C = {RATED_C:g} N.m/rad, limits on",
        Sine(amplitude_rad, f_hz, ramp_s=RATED_RAMP_S), LoadCalculator(RATED_C), limits=True,
        duration_s=duration_s, tags=("rated",))


# --- the ratings envelope (issue 19, item 1; docs/model.md section 6) ------------------------
# The largest actuator sine amplitude at f under gradient loading C that keeps the loading motor
# and the tested actuator within their ratings, each with ENVELOPE_HEADROOM for the tracking
# loop's own excess over the model: (a) the motor speed within speed_max, (b) the RMS motor
# torque within T_m_nominal (the continuous rating), (c) the peak motor torque within the
# drive's limit min(T_m_max, K_d U_d_max), (d) the actuator's voltage within U_a_max; capped at
# the protocol's RATED_AMPLITUDE_RAD. elsd.scenario sits below plant_emulator.params in the
# layers (pyproject.toml), so the functions read the fields of any object that has them (a
# PlantParams or a Ratings), and the shipped parameter file's values are here (SHIPPED_RATINGS;
# tests/unit/test_envelope.py holds them to plant_emulator/data/els_params.yaml).
@dataclass(frozen=True)
class Ratings:
    speed_max: float        # rad/s, the loading motor's speed rating
    N: float                # reducer ratio
    K_s: float              # N.m/rad, the shaft's (torque meter's) stiffness
    T_m_nominal: float      # N.m, the loading motor's continuous torque
    T_m_max: float          # N.m, its peak (the drive's current limit)
    K_d: float              # N.m/V, the DBC drive's constant
    U_d_max: float          # V, its voltage limit
    J_d: float              # kg.m^2, the loading motor's inertia
    B_d: float              # N.m.s/rad, its viscous damping
    sigma2: float           # N.m.s/rad, LuGre viscous friction
    F_c: float              # N.m, Coulomb friction
    F_s: float              # N.m, static (Stribeck peak) friction
    J_a: float              # kg.m^2, the tested actuator's inertia
    B_a: float              # N.m.s/rad, its damping
    K_a: float              # N.m/V, its drive constant
    U_a_max: float          # V, its voltage limit

    @classmethod
    def of(cls, params) -> "Ratings":
        """The ratings of any object with these fields (a plant_emulator PlantParams)."""
        return cls(**{f: float(getattr(params, f)) for f in cls.__dataclass_fields__})


SHIPPED_RATINGS = Ratings(speed_max=1500.0, N=35.0, K_s=1000.0, T_m_nominal=100.0, T_m_max=350.0,
                          K_d=20.0, U_d_max=150.0, J_d=0.003503, B_d=3.9439e-3, sigma2=0.022, F_c=2.7,
                          F_s=3.0, J_a=0.04, B_a=0.244, K_a=10.0, U_a_max=28.0)
ENVELOPE_HEADROOM = 0.9
# the constraints, in the order envelope_limits gives them
ENVELOPE_CONSTRAINTS = ("cap", "speed", "rms_torque", "peak_torque", "voltage")


def sine_motor_torque(params, f_hz, amplitude_rad, c_nm_per_rad: float = RATED_C) -> tuple:
    """(RMS, peak) of the loading motor's torque [N.m] while the loop holds T = C theta_a with
    theta_a = A sin(2 pi f t) (the model of docs/model.md section 6): T_m = J_d w_m' + (B_d +
    sigma2) w_m + F_c sgn(w_m) + T/N, w_m = N (1 + C/K_s) theta_a'. With S = C/N - J_d N k w^2
    and V = (B_d + sigma2) N k w (k = 1 + C/K_s, w = 2 pi f) the linear part is A (S sin + V cos)
    and the Coulomb term a square wave in phase with cos: RMS^2 = A^2 (S^2 + V^2)/2 +
    (4/pi) F_c V A + F_c^2; the peak is bounded by A sqrt(S^2 + V^2) + F_s. Arrays broadcast."""
    s, v = _torque_coefficients(params, np.asarray(f_hz, dtype=float), c_nm_per_rad)
    a = np.asarray(amplitude_rad, dtype=float)
    p = np.hypot(s, v)
    rms = np.sqrt(a * a * p * p / 2.0 + (4.0 / np.pi) * params.F_c * v * a + params.F_c ** 2)
    return rms, a * p + params.F_s


def _torque_coefficients(params, f_hz, c):
    w = 2.0 * np.pi * f_hz
    k = 1.0 + c / params.K_s
    return c / params.N - params.J_d * params.N * k * w * w, (params.B_d + params.sigma2) * params.N * k * w


def envelope_limits(params, f_hz, c_nm_per_rad: float = RATED_C,
                    headroom: float = ENVELOPE_HEADROOM) -> dict:
    """Each constraint's largest amplitude [rad] of a sine at f_hz under gradient loading C
    (docs/model.md section 6), keyed by ENVELOPE_CONSTRAINTS: the protocol's cap, then each
    rating times headroom:
    - speed: N A w (1 + C/K_s) <= h speed_max (speed_limited_amplitude);
    - rms_torque: the RMS motor torque of sine_motor_torque <= h T_m_nominal (the positive root
      of its quadratic in A; 0 if the Coulomb friction alone exceeds it);
    - peak_torque: A sqrt(S^2 + V^2) + F_s <= h min(T_m_max, K_d U_d_max);
    - voltage: the actuator's drive delivers J_a theta'' + B_a theta' - T through K_a:
      A sqrt((J_a w^2 + C)^2 + (B_a w)^2) <= h K_a U_a_max.
    floats for a scalar f_hz, arrays for an array."""
    scalar = np.ndim(f_hz) == 0
    f = np.asarray(f_hz, dtype=float)
    w = 2.0 * np.pi * f
    s, v = _torque_coefficients(params, f, c_nm_per_rad)
    p2 = s * s + v * v
    t_rms, f_c = headroom * params.T_m_nominal, params.F_c
    b = (4.0 / np.pi) * f_c * v
    rms = np.maximum(0.0, (-b + np.sqrt(b * b + 2.0 * p2 * (t_rms * t_rms - f_c * f_c))) / p2) \
        if t_rms > f_c else np.zeros_like(f)
    peak_limit = headroom * min(params.T_m_max, params.K_d * params.U_d_max)
    out = {"cap": np.full_like(f, RATED_AMPLITUDE_RAD),
           "speed": headroom * speed_limited_amplitude(params, f, c_nm_per_rad),
           "rms_torque": rms,
           "peak_torque": np.maximum(0.0, (peak_limit - params.F_s) / np.sqrt(p2)),
           "voltage": headroom * params.K_a * params.U_a_max
           / np.hypot(params.J_a * w * w + c_nm_per_rad, params.B_a * w)}
    return {k: float(v) for k, v in out.items()} if scalar else out


def envelope_amplitude(params, f_hz: float, c_nm_per_rad: float = RATED_C,
                       headroom: float = ENVELOPE_HEADROOM) -> float:
    """The rated sine's actuator amplitude at f_hz: the least of envelope_limits."""
    return min(envelope_limits(params, f_hz, c_nm_per_rad, headroom).values())


def on_bench(scenario: Scenario, params, nominal=SHIPPED_RATINGS) -> Scenario:
    """A rated sine scenario (its actuator a Sine, tagged "rated") re-sized for the bench
    `params`: its amplitude x envelope_amplitude(params) / envelope_amplitude(nominal) at its
    frequency (`nominal`: the ratings the scenario was sized on), so a heavier or weaker bench
    runs at its own envelope (elsd.sim.corners.moved; docs/model.md section 6). Any other
    scenario, and a bench with the nominal envelope, unchanged."""
    act = scenario.actuator
    if "rated" not in scenario.tags or not isinstance(act, Sine):
        return scenario
    ratio = envelope_amplitude(params, act.frequency_hz) / envelope_amplitude(nominal, act.frequency_hz)
    if ratio == 1.0:
        return scenario
    return scenario.with_(actuator=replace(act, amplitude=act.amplitude * ratio))


def binding_constraint(params, f_hz: float, c_nm_per_rad: float = RATED_C,
                       headroom: float = ENVELOPE_HEADROOM) -> str:
    """Which of ENVELOPE_CONSTRAINTS sets envelope_amplitude at f_hz (the first on a tie)."""
    limits = envelope_limits(params, f_hz, c_nm_per_rad, headroom)
    return min(limits, key=limits.get)


def full_amplitude_limit_hz(params, c_nm_per_rad: float = RATED_C, headroom: float = ENVELOPE_HEADROOM,
                            f_max_hz: float = 100.0) -> float:
    """The highest frequency at which the envelope allows the full RATED_AMPLITUDE_RAD (the
    ratings only tighten with frequency here: bisection to 1e-6 Hz)."""
    lo, hi = 1e-3, f_max_hz
    if envelope_amplitude(params, hi, c_nm_per_rad, headroom) >= RATED_AMPLITUDE_RAD:
        return hi
    while hi - lo > 1e-6:
        mid = 0.5 * (lo + hi)
        if envelope_amplitude(params, mid, c_nm_per_rad, headroom) >= RATED_AMPLITUDE_RAD:
            lo = mid
        else:
            hi = mid
    return lo


@dataclass(frozen=True)
class EnvelopeChirp:
    """A linear chirp f0 -> f1 over duration_s (then f1 held) whose amplitude follows the
    envelope at the instantaneous frequency f(t): A(f) = (sum_i L_i(f)^-p)^(-1/p) over the
    constraints' amplitudes L_i of envelope_limits (`ratings`, C), p = SOFT_MIN_P, a smooth
    minimum: at most the envelope's min_i L_i, within a factor 2^(1/p) (4.4 %) of it where two
    constraints cross and equal to it to (L_min/L_other)^p elsewhere. A plain min would make A'
    jump where the binding constraint changes, and with it the angle's speed (A' f' sin phi).
    The angle A sin(phi), its speed and acceleration exact but for A's derivatives in t, from
    central differences of A in f (step AMPLITUDE_DF_HZ)."""
    f0_hz: float
    f1_hz: float
    duration_s: float
    ratings: Ratings
    c_nm_per_rad: float = RATED_C
    SOFT_MIN_P = 16.0
    AMPLITUDE_DF_HZ = 1e-3

    def _soft_min(self, f: np.ndarray) -> np.ndarray:
        limits = np.stack(list(envelope_limits(self.ratings, np.asarray(f, dtype=float),
                                               self.c_nm_per_rad).values()))
        low = limits.min(axis=0)
        return low * np.sum((limits / low) ** -self.SOFT_MIN_P, axis=0) ** (-1.0 / self.SOFT_MIN_P)

    def amplitude(self, f_hz) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A(f), dA/df, d2A/df2 at each frequency."""
        h = self.AMPLITUDE_DF_HZ
        a, up, down = (self._soft_min(np.asarray(f_hz, dtype=float) + d) for d in (0.0, h, -h))
        return a, (up - down) / (2.0 * h), (up - 2.0 * a + down) / (h * h)

    def sample(self, t: np.ndarray) -> Triple:
        t = np.asarray(t, dtype=float)
        k = (self.f1_hz - self.f0_hz) / self.duration_s
        sweeping = t < self.duration_s
        tc = np.minimum(t, self.duration_s)
        f = self.f0_hz + k * tc
        phase = 2.0 * np.pi * (self.f0_hz * tc + 0.5 * k * tc * tc + self.f1_hz * (t - tc))
        w, dw = 2.0 * np.pi * f, np.where(sweeping, 2.0 * np.pi * k, 0.0)
        a, da_df, dda_df = self.amplitude(f)
        da, dda = np.where(sweeping, k * da_df, 0.0), np.where(sweeping, k * k * dda_df, 0.0)
        sn, cs = np.sin(phase), np.cos(phase)
        return (a * sn, da * sn + a * w * cs,
                dda * sn + 2.0 * da * w * cs + a * (dw * cs - w * w * sn))


SCENARIOS = _build()


# --- live loading (issue 21, item 3; docs/model.md section 20) -------------------------------
# The load from the actuator's measured angle and speed each period (Scenario.live_load).
# live-gradient-1hz: the rated 1 Hz sine with eq. 3.24's C = 200 N.m/rad on the measured angle,
# its amplitude scaled so the rated torque holds: the aiding stiffness C against the actuator's
# position-loop stiffness K = K_a Kp = 600 N.m/rad deflects it K / (K - C) = 1.5 times its command
# at low frequency (docs/model.md section 20), so 0.5 rad / 1.5 = 1/3 rad (T peaks near 100 N.m;
# at 0.5 rad it would peak at 144 N.m, 4 % under the 150 N.m over-torque trip).
# live-varying-1hz: a 0.4 rad 1 Hz sine under a LinearLoad whose three coefficients vary in time
# (a stand-in for a flight's: c1 between 100 and 180 N.m/rad, c0 +-5 N.m, c2 0..2 N.m.s/rad; T peaks
# near 95 N.m, inside the rated torque).
ACTUATOR_STIFFNESS = 600.0      # K_a Kp of plant_emulator/data/els_params.yaml (tests/unit/test_live_load.py)
LIVE_GRADIENT_AMPLITUDE_RAD = RATED_AMPLITUDE_RAD * (1.0 - RATED_C / ACTUATOR_STIFFNESS)
LIVE_VARYING_LOAD = SineLinearLoad(c0=(0.0, 5.0, 0.3, 0.0), c1=(140.0, 40.0, 0.5, 0.0),
                                   c2=(1.0, 1.0, 0.7, 0.0))


def _live_profiles() -> dict[str, Scenario]:
    gradient = SCENARIOS["rated-sine-1hz"].with_(
        name="live-gradient-1hz", live_load=True, tags=("rated", "live"),
        actuator=Sine(LIVE_GRADIENT_AMPLITUDE_RAD, 1.0, ramp_s=RATED_RAMP_S),
        description=f"live loading: theta_ref = {LIVE_GRADIENT_AMPLITUDE_RAD:.4g} sin(2 pi 1 t) rad faded in "
                    f"over {RATED_RAMP_S:g} s, T = {RATED_C:g} N.m/rad x the measured theta_a each period "
                    f"(the actuator deflects ~1.5 x its command: T peaks near the rated 100 N.m), limits on")
    varying = SCENARIOS["rated-sine-1hz"].with_(
        name="live-varying-1hz", torque=LIVE_VARYING_LOAD, live_load=True, tags=("rated", "live"),
        actuator=Sine(0.4, 1.0, ramp_s=RATED_RAMP_S),
        description=f"live loading: theta_ref = 0.4 sin(2 pi 1 t) rad faded in over {RATED_RAMP_S:g} s, "
                    f"T = c0 + c1 theta_a + c2 omega_a measured each period, c0 = 5 sin(2 pi 0.3 t) N.m, "
                    f"c1 = 140 + 40 sin(2 pi 0.5 t) N.m/rad, c2 = 1 + sin(2 pi 0.7 t) N.m.s/rad, limits on")
    return {s.name: s for s in (gradient, varying)}


SCENARIOS.update(_live_profiles())
DEFAULT_TUNING_SCENARIO = "rated-sine-1hz"


# Flight profiles (issue 21): `flight:NAME` (a shipped flight, elsd/data/flights/NAME.yaml) or
# `flight:FILE` (a flight file, CSV or els-flight/1 YAML) loads the actuator from the bench's
# measured position and speed each period (live loading, docs/model.md §20); `flight-command:...`
# computes the same hinge moment from the actuator's position command instead (eq. 3.24's way).
# The name is the scenario's name, so a run's records resolve it again.
FLIGHT_PREFIX, FLIGHT_COMMAND_PREFIX = "flight:", "flight-command:"
FLIGHT_SYNTAX = "flight:NAME|FILE or flight-command:NAME|FILE"


def is_flight(name: str) -> bool:
    return name.startswith(FLIGHT_PREFIX) or name.startswith(FLIGHT_COMMAND_PREFIX)


def flight_scenario(name: str) -> Scenario:
    """The scenario of a flight name (FLIGHT_PREFIX or FLIGHT_COMMAND_PREFIX, then a shipped
    flight's name or a file's path); ConfigError naming the file and what is wrong in it."""
    from elsd.flight.profile import BenchFlight, load_flight, resolve_flight

    live = name.startswith(FLIGHT_PREFIX)
    spec = name[len(FLIGHT_PREFIX if live else FLIGHT_COMMAND_PREFIX):]
    bench = BenchFlight(load_flight(resolve_flight(spec)))
    how = "from the measured position and speed" if live else "from the position command"
    return Scenario(
        name, f"flight {spec}: elevator hinge moment of {bench.flight.aero.name} loaded {how}, "
              f"{bench.lead_s:g} s lead-in + {bench.flight.duration_s:g} s, limits on",
        bench, bench, limits=True, duration_s=bench.duration_s, live_load=live, tags=("flight",))


def get_scenario(name: str) -> Scenario:
    """A named scenario (SCENARIOS) or a flight (FLIGHT_SYNTAX); KeyError for an unknown name,
    ConfigError for a flight file with a mistake."""
    if name in SCENARIOS:
        return SCENARIOS[name]
    if is_flight(name):
        return flight_scenario(name)
    raise KeyError(f"unknown scenario {name!r}; known: {', '.join(sorted(SCENARIOS))}, "
                   f"{FLIGHT_SYNTAX}") from None


# --- the sine dwell (issue 18, item 4): the bench's own loading bandwidth -------------------
# The amplitude rule of `elsd experiment bandwidth` (elsd.experiments.bandwidth): the envelope's
# (envelope_amplitude of the shipped parameter file's SHIPPED_RATINGS; DWELL_SPEED_HEADROOM, the
# name kept, is ENVELOPE_HEADROOM and elsd.experiments.SPEED_HEADROOM).
DWELL_SPEED_HEADROOM = ENVELOPE_HEADROOM
# The bandwidth experiment's grid (elsd.experiments.BANDWIDTH_HZ) up to its 25 Hz stretch
# target (docs/results.md section 8), its settle and measurement spans.
DWELL_HZ = (0.5, 1, 2, 3, 5, 7, 10, 12, 15, 20, 25)
DWELL_SETTLE_S, DWELL_MEASURE_S = 1.5, 2.0
# Every step starts on a multiple of DWELL_GRID_S, so on a sample at every control period that
# divides it (1, 2, 4, 5, 10, 20 ms): a step's samples are then those of the bandwidth
# experiment's run at that frequency, shifted by whole periods. The closed loop's response at
# 5 Hz and up depends on where the samples fall on the sine (the friction and the STSMC are not
# linear): the shipped STSMC at 10 Hz measures -0.65 % with the sine starting on a sample and
# +19.9 % with it starting 0.3 ms later (docs/results.md, section 9).
DWELL_GRID_S = 0.02


def dwell_amplitude(f_hz: float, ratings=SHIPPED_RATINGS) -> float:
    """The actuator amplitude of a dwell step at f_hz: the bandwidth experiment's (the envelope)."""
    return envelope_amplitude(ratings, f_hz)


@dataclass(frozen=True)
class DwellStep:
    """One frequency of a dwell: from t0_s, amplitude * env * sin(2 pi f (t - t0_s)), env a
    raised-cosine fade-in over ramp_s, 1 over settle_cycles + measure_cycles whole cycles,
    and a raised-cosine fade-out over fade_out_s, which ends on a zero of the sine (the angle,
    its speed and acceleration are 0 there: the next step starts from the same state)."""
    f_hz: float
    amplitude_rad: float
    t0_s: float
    ramp_s: float
    settle_cycles: int
    measure_cycles: int
    fade_out_s: float

    @property
    def hold_s(self) -> float:
        return (self.settle_cycles + self.measure_cycles) / self.f_hz

    @property
    def measure_start_s(self) -> float:
        return self.t0_s + self.ramp_s + self.settle_cycles / self.f_hz

    @property
    def measure_end_s(self) -> float:
        return self.t0_s + self.ramp_s + self.hold_s

    @property
    def end_s(self) -> float:
        return self.measure_end_s + self.fade_out_s


def _raised_cosine(u: np.ndarray, length: float, rising: bool) -> Triple:
    r = np.pi / length
    if rising:
        return 0.5 * (1.0 - np.cos(r * u)), 0.5 * r * np.sin(r * u), 0.5 * r * r * np.cos(r * u)
    return 0.5 * (1.0 + np.cos(r * u)), -0.5 * r * np.sin(r * u), -0.5 * r * r * np.cos(r * u)



@dataclass(frozen=True)
class SineDwell:
    """Stepped sines, one DwellStep after the other (dwell_steps builds them); 0 after the last.
    Each sample depends on its own t alone (the daemon builds a profile in blocks of t)."""
    steps: tuple[DwellStep, ...]

    def sample(self, t: np.ndarray) -> Triple:
        t = np.asarray(t, dtype=float)
        out = [np.zeros_like(t) for _ in range(3)]
        for s in self.steps:
            idx = np.flatnonzero((t >= s.t0_s) & (t < s.end_s))
            if idx.size == 0:
                continue
            tau = t[idx] - s.t0_s
            env, denv, ddenv = np.ones_like(tau), np.zeros_like(tau), np.zeros_like(tau)
            rising, falling = tau < s.ramp_s, tau >= s.ramp_s + s.hold_s
            for mask, u, length, up in ((rising, tau, s.ramp_s, True),
                                        (falling, tau - s.ramp_s - s.hold_s, s.fade_out_s, False)):
                env[mask], denv[mask], ddenv[mask] = _raised_cosine(u[mask], length, up)
            w = 2.0 * np.pi * s.f_hz
            sn, cs = s.amplitude_rad * np.sin(w * tau), s.amplitude_rad * np.cos(w * tau)
            out[0][idx] = env * sn
            out[1][idx] = denv * sn + env * w * cs
            out[2][idx] = ddenv * sn + 2.0 * denv * w * cs - env * w * w * sn
        return out[0], out[1], out[2]


def dwell_steps(frequencies, settle_s: float = DWELL_SETTLE_S, measure_s: float = DWELL_MEASURE_S,
                ramp_s: float = RATED_RAMP_S, ratings=SHIPPED_RATINGS) -> tuple[DwellStep, ...]:
    """The steps of a dwell over `frequencies`: the bandwidth experiment's amplitude, fade-in
    and spans in whole cycles (settle: ceil(settle_s f) cycles, at least 1; measured:
    round(measure_s f), at least 1, as elsd.metrics.whole_periods counts them), the fade-out
    about ramp_s, ending on a zero of the sine."""
    steps, t0 = [], 0.0
    for f in frequencies:
        f = float(f)
        settle = max(1, int(np.ceil(settle_s * f - 1e-9)))
        measure = max(1, int(round(measure_s * f)))
        # the phase at the step's end, 2 pi f (ramp + hold + fade_out), a whole number of pi
        half_cycles = max(1, int(round(4.0 * f * ramp_s)))
        fade_out = half_cycles / (2.0 * f) - ramp_s
        while fade_out < 0.5 * ramp_s:
            half_cycles += 1
            fade_out = half_cycles / (2.0 * f) - ramp_s
        step = DwellStep(f, dwell_amplitude(f, ratings), t0, ramp_s, settle, measure, fade_out)
        steps.append(step)
        # the next step starts at rest on the DWELL_GRID_S grid (a few ms at 0 in between)
        t0 = DWELL_GRID_S * math.ceil(step.end_s / DWELL_GRID_S - 1e-9)
    return tuple(steps)


def dwell_scenario(name: str, frequencies, settle_s: float = DWELL_SETTLE_S,
                   measure_s: float = DWELL_MEASURE_S) -> Scenario:
    """A sine-dwell profile: rated gradient loading T_ref = C theta_ref (C = 200 N.m/rad), limits
    on, theta_ref the dwell over `frequencies` (dwell_steps)."""
    steps = dwell_steps(frequencies, settle_s, measure_s)
    listing = ", ".join(f"{s.f_hz:g} Hz {s.amplitude_rad:.3g} rad" for s in steps)
    return Scenario(
        name, f"sine dwell, C = {RATED_C:g} N.m/rad, limits on: theta_ref = A sin(2 pi f t) at {listing}; "
              f"each faded in over {RATED_RAMP_S:g} s, settled >= {settle_s:g} s and measured "
              f"~{measure_s:g} s in whole cycles, faded out ~{RATED_RAMP_S:g} s; "
              f"{steps[-1].end_s:.1f} s in all",
        SineDwell(steps), LoadCalculator(RATED_C), limits=True, duration_s=steps[-1].end_s,
        tags=("rated", "dwell"))


DWELL_QUICK_HZ = (1, 10)
SCENARIOS["dwell-rated"] = dwell_scenario("dwell-rated", DWELL_HZ)
SCENARIOS["dwell-quick"] = dwell_scenario("dwell-quick", DWELL_QUICK_HZ)


# --- identification runs (elsd identify, docs/operations.md "Commissioning a bench") ---------
IDENT_CHIRP_NM, IDENT_CHIRP_F0_HZ, IDENT_CHIRP_F1_HZ, IDENT_CHIRP_S = 20.0, 0.5, 20.0, 8.0
IDENT_ACTUATOR_RMS_RAD, IDENT_ACTUATOR_BAND_HZ = 0.15, (0.1, 2.0)
IDENT_TORQUE_RMS_NM, IDENT_TORQUE_BAND_HZ = 12.0, (0.2, 15.0)
IDENT_MULTISINE_S = 8.0


def _identification_profiles() -> dict[str, Scenario]:
    """Ordinary closed-loop profiles with the protections on that excite the loading side for
    the fit: the shipped gains keep the shaft loaded, the fit uses what was measured. Ratings
    (docs/model.md section 6): the chirp's 20 N*m is a fifth of the rated torque, its motor speed
    N T'/K_s peaks at 35 x 20 x 2 pi 20 / 1000 = 88 rad/s; the multisine's actuator (0.15 rad rms,
    peaks ~0.5 rad, ~1.5 rad/s) turns the motor at N w_a ~ 50 rad/s rms, its torque peaks ~40
    N*m; both far inside 1500 rad/s, 100 N*m and the actuator's 28 V."""
    chirp = Scenario(
        "ident-chirp",
        f"identification: T_ref chirp {IDENT_CHIRP_NM:g} N.m, {IDENT_CHIRP_F0_HZ:g} -> "
        f"{IDENT_CHIRP_F1_HZ:g} Hz over {IDENT_CHIRP_S:g} s, actuator held, limits on",
        Hold(), Chirp(IDENT_CHIRP_NM, IDENT_CHIRP_F0_HZ, IDENT_CHIRP_F1_HZ, IDENT_CHIRP_S),
        limits=True, duration_s=IDENT_CHIRP_S, tags=("ident",))
    multisine = Scenario(
        "ident-multisine",
        f"identification: actuator multisine {IDENT_ACTUATOR_RMS_RAD:g} rad rms "
        f"{IDENT_ACTUATOR_BAND_HZ[0]:g}-{IDENT_ACTUATOR_BAND_HZ[1]:g} Hz (seed 11) and T_ref multisine "
        f"{IDENT_TORQUE_RMS_NM:g} N.m rms {IDENT_TORQUE_BAND_HZ[0]:g}-{IDENT_TORQUE_BAND_HZ[1]:g} Hz "
        f"(seed 5), {IDENT_MULTISINE_S:g} s, limits on",
        BandLimitedRandom(IDENT_ACTUATOR_RMS_RAD, *IDENT_ACTUATOR_BAND_HZ, seed=11),
        BandLimitedRandom(IDENT_TORQUE_RMS_NM, *IDENT_TORQUE_BAND_HZ, seed=5),
        limits=True, duration_s=IDENT_MULTISINE_S, tags=("ident",))
    return {s.name: s for s in (chirp, multisine)}


SCENARIOS.update(_identification_profiles())

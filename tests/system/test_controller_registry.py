"""One controller registry: gain files, tuner, daemon configuration, reload and CLIs read the specs.

A law registered in elsd.control.CONTROLLERS and nowhere else must be loadable from a gain file,
runnable by the daemon's configuration, tunable, reloadable: the last test registers one.
"""
from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from elsd.control import CONTROLLERS, Controller, controller_spec, controller_step
from elsd.gains import CONTROLLER_GAINS, default_gain_path, load_gain_file
from plant_emulator.params import load_params

PARAMS = load_params()


def test_each_spec_is_consistent():
    assert list(CONTROLLERS) == ["stsmc", "pid"]
    assert len({s.kind for s in CONTROLLERS.values()}) == len(CONTROLLERS)
    for name, spec in CONTROLLERS.items():
        assert spec.name == name and CONTROLLER_GAINS[name] == spec.gains
        assert len(set(spec.gain_names)) == len(spec.gains)
        for g in spec.gains:
            lo, hi = g.admissible
            assert lo <= g.tuning[0] < g.tuning[1] <= hi and lo <= g.thesis[0] < g.thesis[1] <= hi
        shipped = load_gain_file(default_gain_path(spec.default_gain_file))
        assert shipped.controller == name and tuple(shipped.gains) == spec.gain_names
        block = spec.pack(spec.gain_values(shipped.gains), PARAMS.loading_model(), PARAMS.U_d_max,
                          1e-3, 250.0)
        assert block.shape == (spec.n_coef,)


def test_the_controller_step_runs_each_specs_kernel():
    for name, spec in CONTROLLERS.items():
        gains = load_gain_file(default_gain_path(spec.default_gain_file)).gains
        ctrl = Controller(name, gains, PARAMS.loading_model(), PARAMS.U_d_max, 1e-3)
        law_state = np.zeros(spec.n_state)
        for k in range(50):
            u = ctrl.step(10.0 + 0.1 * k, 20.0, 0.0, 0.0)
            law = spec.step(law_state, ctrl.coef, 10.0 + 0.1 * k, 20.0, 0.0, 0.0)
            assert u == law          # both switches off: the command is the law's, bit for bit


def test_a_name_not_registered_is_refused_with_the_registered_ones():
    with pytest.raises(ValueError, match=r"^controller must be one of stsmc, pid, got 'lqr'$"):
        controller_spec("lqr")
    with pytest.raises(ValueError, match="one of stsmc, pid"):
        Controller("lqr", {}, PARAMS.loading_model(), PARAMS.U_d_max, 1e-3)
    spec = controller_spec("pid")
    with pytest.raises(ValueError, match=r"^pid takes 3 gains \(Kp, Ki, Kd\), got 2$"):
        spec.gain_values([1.0, 2.0])


def test_the_daemon_configuration_and_the_clis_offer_the_registered_controllers(tmp_path):
    from elsd.cli import build_parser
    from elsd.daemon.config import load_config
    from elsd.schema import ConfigError

    path = tmp_path / "elsd.yaml"
    path.write_text("controller: {type: lqr}\n")
    with pytest.raises(ConfigError, match=r"field controller.type: must be one of stsmc, pid, got 'lqr'"):
        load_config(path)
    for argv in (["tune", "--controller", "lqr"], ["demo", "--controller", "lqr"]):
        with pytest.raises(SystemExit):
            build_parser().parse_args(argv)
    for name in CONTROLLERS:
        assert build_parser().parse_args(["demo", "--controller", name]).controller == name


def test_a_law_registered_once_reaches_every_consumer(tmp_path):
    # A proportional law on the PID's kernel (Ki = Kd = 0), registered before the consumers are
    # imported, as elsd/control/__init__.py registers the shipped laws.
    code = textwrap.dedent(f"""
        import numpy as np
        import elsd.control as control
        from elsd.control import pid
        from elsd.control.spec import ControllerSpec, GainSpec

        control.CONTROLLERS["p"] = ControllerSpec(
            name="p", kind=pid.SPEC.kind,
            gains=(GainSpec("Kp", "V/(N*m)", (1e-4, 25.0), (1e-4, 25.0), (0.0, 1e3)),),
            n_coef=pid.N_COEF, n_state=pid.N_STATE, step=pid.pid_step,
            pack=lambda g, model, u_max, dt, bw: pid.pid_coefficients(g[0], 0.0, 0.0, u_max, dt, bw),
            default_gain_file="pid_gwo", retune=pid.pid_retune)

        import dataclasses, pathlib
        from elsd.cli import build_parser
        from elsd.daemon import reload
        from elsd.daemon.config import load_config
        from elsd.gains import default_gain_path, load_gain_file, write_gain_file
        from elsd.tune.tuner import tuning_bounds

        tmp = pathlib.Path({str(tmp_path)!r})
        shipped = load_gain_file(default_gain_path("pid_gwo"))
        gain_file = dataclasses.replace(shipped, controller="p", gains={{"Kp": 0.05}}, compensation="none",
                                        observer="none", observer_bandwidth_hz=None, robust=None, law_options=None)
        write_gain_file(tmp / "p.yaml", gain_file)
        assert load_gain_file(tmp / "p.yaml").gains == {{"Kp": 0.05}}
        (tmp / "elsd.yaml").write_text("controller: {{type: p, gain_file: p.yaml}}\\n")
        config = load_config(tmp / "elsd.yaml")
        assert config.controller == "p" and config.gain_file.gains == {{"Kp": 0.05}}
        lb, ub = tuning_bounds("p")
        assert lb.tolist() == [1e-4] and ub.tolist() == [25.0]
        assert build_parser().parse_args(["tune", "--controller", "p", "--out", "x.yaml"]).controller == "p"
        model, u_max = config.params.loading_model(), config.params.U_d_max
        ctrl = control.Controller("p", {{"Kp": 0.05}}, model, u_max, 1e-3)
        twin = control.Controller("pid", {{"Kp": 0.05, "Ki": 0.0, "Kd": 0.0}}, model, u_max, 1e-3)
        assert [ctrl.step(t, 30.0, 0.0, 0.0) for t in range(5)] == [twin.step(t, 30.0, 0.0, 0.0) for t in range(5)]
        (tmp / "p2.yaml").write_text((tmp / "p.yaml").read_text().replace("0.05", "0.1"))
        prepared = reload.prepare(tmp / "p2.yaml", "p", model, u_max, 1e-3)
        u_last = ctrl.step(5.0, 30.0, 0.0, 0.0)
        reload.swap(ctrl, prepared.coef, error=25.0, dt_ref=0.0)
        assert abs(ctrl.step(5.0, 30.0, 0.0, 0.0) - u_last) < 1e-12     # bumpless
        print("ok")
        """)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "ok"

"""The controller configs' table (modelgen.config_schema) against what it feeds: the C config
structs (member names and order), the C *_init checks (every field the table calls > 0 or
>= 0 is rejected below that by init, in C), and the experiment-file validation."""
import math

import pytest

from modelgen.config_schema import SCHEMAS
from pyadapt.cli import main
from pyadapt.controllers.craig import Craig, CraigConfig
from pyadapt.controllers.ekf import EKF, EKFConfig
from pyadapt.controllers.lee_khalil import LeeKhalil, LeeKhalilConfig
from pyadapt.model import load_robot
from pyadapt.native.bindings import _c_config, load_model_lib
from pyadapt.status import PA_ERR_CONFIG, PA_OK

ROBOT = "scara4"   # 4 joints, one prismatic, friction extras
CONTROLLERS = {"lk": (LeeKhalil, LeeKhalilConfig), "craig": (Craig, CraigConfig),
               "ekf": (EKF, EKFConfig)}


def _config(kind):
    model = load_robot(ROBOT)
    ffi, lib = load_model_lib(ROBOT)
    cls, cfg_cls = CONTROLLERS[kind]
    _, cfg = _c_config(ffi, ROBOT, cls(model, cfg_cls()), 2e-3, model.torque_limit)
    return model, ffi, lib, cfg


def _init(ffi, lib, kind, cfg):
    c = ffi.new(f"{ROBOT}_{kind} *")
    return getattr(lib, f"{ROBOT}_{kind}_init")(c, cfg)


@pytest.mark.parametrize("kind", sorted(SCHEMAS))
def test_struct_members_are_the_table_in_order(kind):
    _, ffi, _, _ = _config(kind)
    members = [name for name, _ in ffi.typeof(f"{ROBOT}_{kind}_config").fields]
    assert members == [f.name for f in SCHEMAS[kind]]


@pytest.mark.parametrize("kind", sorted(SCHEMAS))
def test_init_rejects_what_the_table_calls_invalid(kind):
    model, ffi, lib, cfg = _config(kind)
    assert _init(ffi, lib, kind, cfg) == PA_OK
    checked = [f for f in SCHEMAS[kind] if f.valid]
    assert checked, kind
    for f in checked:
        bad = [-1.0, math.nan, math.inf] + ([0.0] if f.valid == "> 0" else [])
        for value in bad:
            trial = ffi.new(f"{ROBOT}_{kind}_config *", cfg[0])
            if f.size:
                getattr(trial, f.name)[0] = value
            else:
                setattr(trial, f.name, value)
            assert _init(ffi, lib, kind, trial) == PA_ERR_CONFIG, (f.name, value)
        if f.valid == ">= 0":   # the boundary itself is valid
            trial = ffi.new(f"{ROBOT}_{kind}_config *", cfg[0])
            if f.size:
                getattr(trial, f.name)[0] = 0.0
            else:
                setattr(trial, f.name, 0.0)
            assert _init(ffi, lib, kind, trial) == PA_OK, f.name


EXPERIMENT = """robot = "scara4"
controller = "{controller}"
duration = 0.1
Ts = 0.002
[trajectory]
kind = "sines"
amplitude = [0.1, 0.1, 0.02, 0.1]
y0 = [0.0, 0.0, 0.1, 0.0]
[params]
{key} = {value}
"""


@pytest.mark.parametrize("kind,controller", [("lk", "lee-khalil"), ("craig", "craig"),
                                             ("ekf", "ekf")])
def test_experiment_files_refuse_what_the_table_calls_invalid(kind, controller, tmp_path, capsys):
    cfg_fields = set(CONTROLLERS[kind][1].__dataclass_fields__)
    checked = [f for f in SCHEMAS[kind] if f.valid and f.name in cfg_fields]
    assert checked
    for f in checked:
        path = tmp_path / f"{f.name}.toml"
        value = 0.0 if f.valid == "> 0" else -1.0
        path.write_text(EXPERIMENT.format(controller=controller, key=f.name, value=value))
        assert main(["simulate", str(path), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert f"params.{f.name}" in err, err
        assert not (tmp_path / "out").exists()


def test_pd_check_every_is_a_non_negative_integer(tmp_path, capsys):
    """C init, the Python config and an experiment file refuse a negative pd_check_every;
    0 (every sample) and 10 are valid."""
    from pyadapt.controllers.ekf import EKF, EKFConfig
    model, ffi, lib, cfg = _config("ekf")
    for value, status in ((-1, PA_ERR_CONFIG), (0, PA_OK), (10, PA_OK)):
        trial = ffi.new(f"{ROBOT}_ekf_config *", cfg[0])
        trial.pd_check_every = value
        assert _init(ffi, lib, "ekf", trial) == status, value
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="pd_check_every"):
            EKF(model, EKFConfig(pd_check_every=bad))
    for value, fragment in ((-1, "must be an integer >= 0"), (2.5, "expected an integer")):
        path = tmp_path / "e.toml"
        path.write_text(EXPERIMENT.format(controller="ekf", key="pd_check_every", value=value))
        assert main(["simulate", str(path), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert "params.pd_check_every: " in err and fragment in err, err
        assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("kind", sorted(SCHEMAS))
def test_every_field_the_python_config_shares_reaches_the_c_struct(kind):
    """The cffi fill (pyadapt.native.bindings._c_config) carries every field the Python config
    and the table have in common: changing one field alone changes that C member (a field the
    fill forgot would stay at its zero). Ts is the loop's sample time, passed separately."""
    import dataclasses

    import numpy as np

    model, ffi, _, base = _config(kind)
    cls, cfg_cls = CONTROLLERS[kind]
    shared = [f.name for f in SCHEMAS[kind]
              if f.name in cfg_cls.__dataclass_fields__ and f.name != "Ts"]
    assert len(shared) >= 10, shared

    def member(cfg, name):
        v = getattr(cfg, name)
        return float(v) if isinstance(v, (int, float)) else np.array(list(v), float)

    checked = []
    for name in shared:
        default = getattr(cfg_cls(), name)
        if isinstance(default, bool) or default is None:
            continue
        if isinstance(default, str):
            candidates = ["discrete"] if name == "integrator" else []
        elif isinstance(default, int):
            candidates = [default + 3]
        else:
            d = np.asarray(default, float)
            candidates = [(d * 1.5 + 0.25).tolist(), (-(np.abs(d) * 1.5 + 0.25)).tolist()]
        for value in candidates:
            try:
                ctrl = cls(model, dataclasses.replace(cfg_cls(), **{name: value}))
            except ValueError:
                continue
            _, cfg = _c_config(ffi, ROBOT, ctrl, 2e-3, model.torque_limit)
            assert not np.array_equal(member(cfg, name), member(base, name)), (kind, name)
            checked.append(name)
            break
    assert len(checked) >= 10 and "reinit_after" in checked, checked

"""Figures: units from the joint type, one panel per joint, parameters grouped per link."""
import matplotlib.pyplot as plt
import numpy as np

from pyadapt.studies import plots
from pyadapt.model import load_robot
from pyadapt.sim.simulate import SimResult


def _result(model, steps=50):
    rng = np.random.default_rng(0)
    t = np.arange(steps) * 1e-3
    q = rng.normal(size=(steps, model.n))
    return SimResult(t=t, q=q, qd=q, q_des=0.9 * q, qd_des=q, torque=q,
                     theta_hat=model.theta_true + rng.normal(size=(steps, model.p)),
                     estimates={"q_hat": q + 1e-3})


def test_units_follow_the_joint_type():
    scara = load_robot("scara4")   # q1, q2 revolute, d3 prismatic, q4 revolute
    assert scara.joint_types == ["revolute", "revolute", "prismatic", "revolute"]
    assert [scara.units(i) for i in range(4)] == [("rad", "Nm"), ("rad", "Nm"), ("m", "N"),
                                                  ("rad", "Nm")]
    assert load_robot("planar2").joint_types == ["revolute", "revolute"]


def test_run_figures_label_each_joint_panel_with_its_unit(tmp_path, monkeypatch):
    scara = load_robot("scara4")
    labels = {}

    def keep(fig, path):   # record every panel's y label instead of only writing the file
        labels[path.name] = [ax.get_ylabel() for ax in fig.axes]
        plt.close(fig)
        return path
    monkeypatch.setattr(plots, "_save", keep)
    files = plots.run_figures(_result(scara), scara, tmp_path)
    assert [f.name for f in files] == ["tracking.png", "tracking_error.png", "parameters.png",
                                       "torque.png", "observer_error.png"]
    assert labels["torque.png"] == ["q1\n(Nm)", "q2\n(Nm)", "d3\n(N)", "q4\n(Nm)"]
    assert labels["tracking_error.png"][2] == "d3\nq - q_d (m)"
    assert labels["tracking.png"][0] == "q1\n(rad)"
    # 19 parameters: one panel per joint that owns some
    assert labels["parameters.png"] == [f"{j}\nrel. error" for j in scara.joints]


def test_parameter_groups_cover_every_parameter_once():
    for name in ("ur5", "scara4", "carleton"):
        model = load_robot(name)
        groups = plots._parameter_groups(model)
        flat = sorted(k for _, ks in groups for k in ks)
        assert flat == list(range(model.p))
        for owner, ks in groups:
            if owner != "other":
                assert all(model.parameter_names[k].startswith(owner + "_") for k in ks)
    assert [g for g, _ in plots._parameter_groups(load_robot("carleton"))] == ["other"]


def test_bar_chart_goes_log_when_values_span_decades(tmp_path, monkeypatch):
    scales = []

    def keep(fig, path):
        scales.append(fig.axes[0].get_yscale())
        plt.close(fig)
        return path
    monkeypatch.setattr(plots, "_save", keep)
    plots.bar_chart(["a", "b", "c"], [1.0, 2.0, 3.0], tmp_path / "x.png", "Nm", "")
    plots.bar_chart(["a", "b", "c"], [1e-3, 0.5, 3.0], tmp_path / "y.png", "Nm", "")
    assert scales == ["linear", "log"]

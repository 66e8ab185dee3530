"""modelgen's own URDF reader (modelgen/urdf.py) against Pinocchio's URDF parser: rotations
from rpy, and the dynamics of a chain with rotated origins, rotated inertial frames, an
unaligned axis, a prismatic joint, a fixed joint and friction."""
import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")

from modelgen import derive, load_spec  # noqa: E402
from modelgen.numeric import NumericModel  # noqa: E402
from modelgen.urdf import rpy_matrix  # noqa: E402

URDF = """<?xml version="1.0"?>
<robot name="odd">
  <link name="base"/>
  <link name="l1">
    <inertial><origin xyz="0.05 0.02 0.1" rpy="0.3 -0.2 0.7"/><mass value="2.0"/>
      <inertia ixx="0.04" ixy="0.001" ixz="-0.002" iyy="0.05" iyz="0.003" izz="0.03"/></inertial>
  </link>
  <link name="l2">
    <inertial><origin xyz="0.2 0 0"/><mass value="1.5"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/></inertial>
  </link>
  <link name="l2b">
    <inertial><origin xyz="0.01 0.0 0.03" rpy="1.0 0 0"/><mass value="0.3"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/></inertial>
  </link>
  <link name="l3">
    <inertial><mass value="0.8"/>
      <inertia ixx="0.004" ixy="0" ixz="0" iyy="0.004" iyz="0" izz="0.002"/></inertial>
  </link>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.2" rpy="0.1 0.2 0.3"/><axis xyz="0.3 0.5 0.8"/>
    <limit effort="50" lower="-2" upper="2" velocity="1"/>
    <dynamics damping="0.2" friction="0.1"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0.1 0.0 0.3" rpy="-0.4 0 1.2"/><axis xyz="0 1 0"/>
    <limit effort="30" lower="-3" upper="3" velocity="1"/>
  </joint>
  <joint name="fix" type="fixed">
    <parent link="l2"/><child link="l2b"/><origin xyz="0.3 0 0" rpy="0 0.5 0"/>
  </joint>
  <joint name="j3" type="prismatic">
    <parent link="l2b"/><child link="l3"/>
    <origin xyz="0 0.05 0.1"/><axis xyz="0 0 1"/>
    <limit effort="20" lower="-0.2" upper="0.2" velocity="1"/>
  </joint>
</robot>
"""

SPEC = """name = "odd"
[model]
kind = "urdf"
file = "odd.urdf"
root = "base"
tip = "l3"
gravity = [0.0, 0.0, -9.81]
parameters = "standard"
extras = ["viscous", "coulomb"]
"""


def test_rpy_matches_pinocchio():
    rng = np.random.default_rng(3)
    for rpy in rng.uniform(-np.pi, np.pi, (50, 3)):
        assert np.allclose(rpy_matrix(*rpy), pin.rpy.rpyToMatrix(*rpy), atol=1e-14)


def test_odd_chain_matches_pinocchio(tmp_path):
    (tmp_path / "odd.urdf").write_text(URDF)
    (tmp_path / "odd.toml").write_text(SPEC)
    spec = load_spec(tmp_path / "odd.toml")
    ours = NumericModel(derive(spec))
    model = pin.buildModelFromXML(URDF)
    model.gravity = pin.Motion(np.array([0.0, 0.0, -9.81]), np.zeros(3))
    data = model.createData()
    assert [b.type for b in spec.chain.bodies] == ["revolute", "revolute", "prismatic"]
    assert spec.torque_limit == (50.0, 30.0, 20.0)
    assert spec.chain.bodies[0].position_range == (-2.0, 2.0)
    assert spec.chain.bodies[0].extras == {"fv": 0.2, "fc": 0.1}
    rng = np.random.default_rng(4)
    th = ours.theta_true
    for _ in range(20):
        q, qd, a = rng.uniform(-1, 1, 3), rng.normal(size=3), rng.normal(size=3)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        assert np.allclose(ours.mass_matrix(q, th), M, rtol=1e-10, atol=1e-12)
        tau = pin.rnea(model, data, q, qd, a)
        fric = np.array([0.2 * qd[0] + 0.1 * np.sign(qd[0]), 0.0, 0.0])   # j1's <dynamics>
        ours_tau = ours.mass_matrix(q, th) @ a + ours.bias(q, qd, th)
        assert np.allclose(ours_tau - ours.friction(qd, th), tau, rtol=1e-10, atol=1e-10)
        assert np.allclose(ours.friction(qd, th), fric, atol=1e-12)   # from <dynamics>

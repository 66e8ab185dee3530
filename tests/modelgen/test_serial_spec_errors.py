"""Malformed specs of kinds "urdf" and "serial": one SpecError naming the spec file, the key and
what is wrong (for URDF problems also the URDF file and the offending link or joint); the CLI
exits with code 2, prints one `error: ...` line and writes nothing."""
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import run_cli

from modelgen import SpecError, load_spec
from modelgen.cli import main

ROBOTS = Path(__file__).resolve().parents[2] / "robots"


# --- a small URDF: base -(j1, z)- l1 -(j2, y)- l2 -(j3, y)- l3 -------------------------------
def inertial(mass=1.0):
    return (f'<inertial><origin xyz="0 0 0.1" rpy="0 0 0"/><mass value="{mass}"/>'
            '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.005"/></inertial>')


def link(name, mass=1.0, with_inertial=True):
    return f'<link name="{name}">{inertial(mass) if with_inertial else ""}</link>'


def joint(name, parent, child, kind="revolute", axis="0 1 0", xyz="0 0 0.3"):
    axis_tag = f'<axis xyz="{axis}"/>' if axis is not None else ""
    limit = ('<limit lower="-3" upper="3" effort="10" velocity="2"/>'
             if kind in ("revolute", "prismatic") else "")
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{xyz}" rpy="0 0 0"/>{axis_tag}{limit}</joint>')


def robot(links, joints):
    return ('<?xml version="1.0"?>\n<robot name="toy">\n  ' + "\n  ".join(links + joints)
            + "\n</robot>\n")


LINKS = [link("base"), link("l1"), link("l2"), link("l3")]
JOINTS = [joint("j1", "base", "l1", axis="0 0 1"), joint("j2", "l1", "l2"),
          joint("j3", "l2", "l3")]
GOOD_URDF = robot(LINKS, JOINTS)
FINGER = [link("finger", mass=0.5)], [joint("finger_joint", "l2", "finger", kind="prismatic",
                                            axis="1 0 0")]
URDF_SPEC = '''name = "toy"

[model]
kind = "urdf"
file = "toy.urdf"
root = "base"
tip = "l3"
parameters = "standard"
'''


def urdf_spec(*replacements, append=""):
    text = URDF_SPEC
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new)
    return text + append


# --- a small DH table: two links in a vertical plane -----------------------------------------
DH_SPEC = '''name = "dh2"
joints = ["q1", "q2"]

[model]
kind = "serial"
convention = "dh"
gravity = [0.0, -9.81, 0.0]
extras = ["viscous"]

[[model.links]]
a = 0.4
mass = 2.0
com = [-0.2, 0.0, 0.0]
inertia = [0.002, 0.03, 0.03, 0.0, 0.0, 0.0]
viscous = 0.2

[[model.links]]
a = 0.3
mass = 1.0
com = [-0.15, 0.0, 0.0]
inertia = [0.001, 0.01, 0.01, 0.0, 0.0, 0.0]
viscous = 0.1
'''
LINK1 = DH_SPEC.index("[[model.links]]")
LINK2 = DH_SPEC.index("[[model.links]]", LINK1 + 1)


def dh(old, new, in_link2=False, constants=""):
    """DH_SPEC with `old` replaced by `new` (in the second [[model.links]] if in_link2) and a
    [constants] table with the lines `constants`."""
    start = LINK2 if in_link2 else 0
    assert old in DH_SPEC[start:], old
    text = DH_SPEC[:start] + DH_SPEC[start:].replace(old, new, 1)
    if constants:
        text = text.replace("[model]\n", f"[constants]\n{constants}\n[model]\n", 1)
    return text


def write(tmp_path, spec_text, urdf_text=GOOD_URDF, urdf_name="toy.urdf"):
    spec = tmp_path / "robot.toml"
    spec.write_text(spec_text)
    if urdf_text is not None:
        (tmp_path / urdf_name).write_text(urdf_text)
    return spec


def spec_error(spec) -> SpecError:
    with pytest.raises(SpecError) as info:
        load_spec(spec)
    return info.value


def ur5_text():
    return (ROBOTS / "urdf" / "ur5_robot.urdf").read_text()


def ur5_without_forearm_inertial():
    text = ur5_text()
    new = re.sub(r'(<link name="forearm_link">.*?)<inertial>.*?</inertial>', r"\1", text,
                 count=1, flags=re.S)
    assert new != text
    return new


def ur5_with_elbow(kind):
    text = ur5_text()
    old = '<joint name="elbow_joint" type="revolute">'
    assert old in text
    return text.replace(old, f'<joint name="elbow_joint" type="{kind}">')


UR5_SPEC = urdf_spec(('file = "toy.urdf"', 'file = "ur5_robot.urdf"'),
                     ('root = "base"', 'root = "base_link"'), ('tip = "l3"', 'tip = "tool0"'))

# case -> (spec text, URDF text (None: not written), URDF file name, key, message fragments)
URDF_CASES = {
    "inertial_without_mass": (URDF_SPEC, GOOD_URDF.replace('<mass value="1.0"/>', "", 2),
                              "toy.urdf", "model.file", ["'l1'", "needs <mass> and <inertia>"]),
    "negative_urdf_mass": (URDF_SPEC, GOOD_URDF.replace('<mass value="1.0"/>',
                                                        '<mass value="-1.0"/>'),
                           "toy.urdf", "model.file", ["'l1'", "negative mass"]),
    "nan_urdf_mass": (URDF_SPEC, GOOD_URDF.replace('<mass value="1.0"/>', '<mass value="nan"/>'),
                      "toy.urdf", "model.file", ["'l1'", "non-finite"]),
    "loop_two_parents": (URDF_SPEC, robot(LINKS, JOINTS + [joint("j4", "l1", "l3")]),
                         "toy.urdf", "model.file",
                         ["kinematic loop", "'l3'", "'j3'", "'j4'"]),
    "loop_cycle": (URDF_SPEC, robot(LINKS + [link("l0")],
                                    [joint("j1", "l3", "l1", axis="0 0 1"), JOINTS[1], JOINTS[2],
                                     joint("j0", "base", "l0")]),
                   "toy.urdf", "model.file", ["kinematic loop", "'l3'"]),
    "floating_joint_on_path": (URDF_SPEC, robot(LINKS, [joint("j1", "base", "l1", "floating",
                                                              axis=None), *JOINTS[1:]]),
                               "toy.urdf", "model.file", ["'j1'", "type 'floating'",
                                                          "supported: revolute"]),
    "planar_joint_on_path": (URDF_SPEC, robot(LINKS, [JOINTS[0], joint("j2", "l1", "l2", "planar",
                                                                       axis="0 0 1"), JOINTS[2]]),
                             "toy.urdf", "model.file", ["'j2'", "type 'planar'"]),
    "planar_joint_ur5": (UR5_SPEC, ur5_with_elbow("planar"), "ur5_robot.urdf", "model.file",
                         ["'elbow_joint'", "type 'planar'"]),
    "unknown_joint_type": (URDF_SPEC, robot(LINKS, [JOINTS[0], joint("j2", "l1", "l2", "hinge"),
                                                    JOINTS[2]]),
                           "toy.urdf", "model.file", ["'j2'", "type 'hinge'"]),
    "unknown_root": (urdf_spec(('root = "base"', 'root = "bse"')), GOOD_URDF, "toy.urdf",
                     "model.root", ["link 'bse' is not in", "links: base, l1, l2, l3"]),
    "unknown_tip": (urdf_spec(('tip = "l3"', 'tip = "l9"')), GOOD_URDF, "toy.urdf", "model.tip",
                    ["link 'l9' is not in"]),
    "tip_not_below_root": (urdf_spec(('root = "base"', 'root = "l2"'),
                                     ('tip = "l3"', 'tip = "l1"')),
                           GOOD_URDF, "toy.urdf", "model.tip",
                           ["link 'l1' is not below root 'l2'"]),
    "tip_is_root": (urdf_spec(('tip = "l3"', 'tip = "base"')), GOOD_URDF, "toy.urdf", "model.tip",
                    ["no moving joint between 'base' and 'base'"]),
    "missing_urdf_file": (urdf_spec(('file = "toy.urdf"', 'file = "nowhere.urdf"')), None,
                          "nowhere.urdf", "model.file", ["not found"]),
    "urdf_file_is_a_folder": (urdf_spec(('file = "toy.urdf"', 'file = "."')), None, "",
                              "model.file", ["is a folder"]),
    "truncated_xml": (URDF_SPEC, GOOD_URDF[:GOOD_URDF.index('<joint name="j3"') + 30],
                      "toy.urdf", "model.file", ["not well-formed XML"]),
    "not_xml": (URDF_SPEC, "this is not XML\n", "toy.urdf", "model.file",
                ["not well-formed XML"]),
    "empty_urdf": (URDF_SPEC, "", "toy.urdf", "model.file", ["not well-formed XML"]),
    "xml_not_a_robot": (URDF_SPEC, '<?xml version="1.0"?>\n<sdf version="1.6"/>\n', "toy.urdf",
                        "model.file", ["root element is <sdf>", "expected <robot>"]),
    "joint_without_child": (URDF_SPEC, GOOD_URDF.replace('<child link="l3"/>', ""), "toy.urdf",
                            "model.file", ["'j3'", "<child"]),
    "link_without_name": (URDF_SPEC, GOOD_URDF.replace('<link name="l3">', "<link>"), "toy.urdf",
                          "model.file", ["<link>", "has no name"]),
    "duplicate_link": (URDF_SPEC, robot(LINKS + [link("l2")], JOINTS), "toy.urdf", "model.file",
                       ["duplicate link name 'l2'"]),
    "joint_to_unknown_link": (URDF_SPEC, robot(LINKS, JOINTS + [joint("j9", "l3", "ghost")]),
                              "toy.urdf", "model.file", ["'j9'", "unknown link 'ghost'"]),
    "unlocked_joint_off_chain": (URDF_SPEC, robot(LINKS + FINGER[0], JOINTS + FINGER[1]),
                                 "toy.urdf", "model.lock",
                                 ["'finger_joint'", "hangs off the chain",
                                  "model.lock.finger_joint = position"]),
    "lock_unknown_joint": (URDF_SPEC + "\n[model.lock]\nfingr_joint = 0.0\n",
                           robot(LINKS + FINGER[0], JOINTS + FINGER[1]), "toy.urdf",
                           "model.lock.fingr_joint", ["no joint 'fingr_joint'"]),
    "lock_joint_on_path": (URDF_SPEC + "\n[model.lock]\nj2 = 0.0\n", GOOD_URDF, "toy.urdf",
                           "model.lock.j2", ["between root and tip cannot be locked"]),
    "lock_floating_joint": (URDF_SPEC + "\n[model.lock]\nfinger_joint = 0.0\n",
                            robot(LINKS + FINGER[0], JOINTS + [joint(
                                "finger_joint", "l2", "finger", "floating", axis=None)]),
                            "toy.urdf", "model.lock.finger_joint", ["cannot lock a floating"]),
    "lock_not_a_number": (URDF_SPEC + '\n[model.lock]\nfinger_joint = "closed"\n',
                          robot(LINKS + FINGER[0], JOINTS + FINGER[1]), "toy.urdf",
                          "model.lock.finger_joint", ["unknown symbol 'closed'"]),
    "zero_axis": (URDF_SPEC, robot(LINKS, [JOINTS[0], joint("j2", "l1", "l2", axis="0 0 0"),
                                           JOINTS[2]]),
                  "toy.urdf", "model.file", ["'j2'", "zero axis"]),
    "zero_axis_locked_joint": (URDF_SPEC + "\n[model.lock]\nfinger_joint = 0.01\n",
                               robot(LINKS + FINGER[0], JOINTS + [joint(
                                   "finger_joint", "l2", "finger", "prismatic", axis="0 0 0")]),
                               "toy.urdf", "model.file", ["'finger_joint'", "zero axis"]),
    "axis_two_numbers": (URDF_SPEC, robot(LINKS, [JOINTS[0], joint("j2", "l1", "l2", axis="0 1"),
                                                  JOINTS[2]]),
                         "toy.urdf", "model.file", ["'j2'", "three finite numbers"]),
    "unknown_model_key": (URDF_SPEC + 'tipp = "l3"\n', GOOD_URDF, "toy.urdf", "model.tipp",
                          ["unknown key", "root", "tip"]),
    "serial_key_in_urdf": (URDF_SPEC + 'convention = "dh"\n', GOOD_URDF, "toy.urdf",
                           "model.convention", ["unknown key"]),
    "root_not_a_string": (urdf_spec(('root = "base"', "root = 1")), GOOD_URDF, "toy.urdf",
                          "model.root", ["expected a non-empty string"]),
    "missing_tip": (urdf_spec(('tip = "l3"\n', "")), GOOD_URDF, "toy.urdf", "model.tip",
                    ["missing required key"]),
    "parameter_unknown_quantity": (urdf_spec(('parameters = "standard"',
                                              'parameters = ["j2_mx", "j2_mass"]')),
                                   GOOD_URDF, "toy.urdf", "model.parameters[1]",
                                   ["'j2_mass' is not a link quantity"]),
    "parameter_unknown_joint": (urdf_spec(('parameters = "standard"',
                                           'parameters = ["j7_mx"]')),
                                GOOD_URDF, "toy.urdf", "model.parameters[0]",
                                ["'j7_mx' is not a link quantity"]),
    # the base joint turns about z, parallel to gravity: its body's mass never enters tau
    "parameter_not_identifiable": (urdf_spec(('parameters = "standard"',
                                              'parameters = ["j1_m", "j2_mx"]')),
                                   GOOD_URDF, "toy.urdf", "model.parameters",
                                   ["'j1_m' is not identifiable"]),
    "parameter_listed_twice": (urdf_spec(('parameters = "standard"',
                                          'parameters = ["j2_mx", "j2_mx"]')),
                               GOOD_URDF, "toy.urdf", "model.parameters[1]", ["listed twice"]),
    "parameters_empty_list": (urdf_spec(('parameters = "standard"', "parameters = []")),
                              GOOD_URDF, "toy.urdf", "model.parameters", ["is empty"]),
    "parameters_unknown_mode": (urdf_spec(('parameters = "standard"', 'parameters = "all"')),
                                GOOD_URDF, "toy.urdf", "model.parameters",
                                ['"standard", "physical", "base" or a list', "'all'"]),
    "override_unknown_parameter": (URDF_SPEC + "\n[parameters.j9_m]\ninitial = 1.0\n", GOOD_URDF,
                                   "toy.urdf", "parameters.j9_m",
                                   ["not a parameter of this model", "j2_m"]),
    "override_unknown_key": (URDF_SPEC + "\n[parameters.j2_m]\ntrue = 1.0\n", GOOD_URDF,
                             "toy.urdf", "parameters.j2_m.true", ["unknown key"]),
    "override_initial_outside_bounds": (URDF_SPEC + "\n[parameters.j2_m]\ninitial = 50.0\n",
                                        GOOD_URDF, "toy.urdf", "parameters.j2_m",
                                        ["initial 50.0 lies outside its bounds"]),
    "override_bounds_exclude_true": (URDF_SPEC + "\n[parameters.j2_m]\nbounds = [2.0, 3.0]\n",
                                     GOOD_URDF, "toy.urdf", "parameters.j2_m",
                                     ["true value 1.0 lies outside [2.0, 3.0]"]),
    "initial_outside_bounds": (URDF_SPEC + "initial = 5.0\n", GOOD_URDF, "toy.urdf",
                               "model.initial", ["lies outside its bounds"]),
    "initial_list_wrong_length": (URDF_SPEC + "initial = [1.0, 2.0]\n", GOOD_URDF, "toy.urdf",
                                  "model.initial", ["expected 30 values"]),
    "bounds_not_positive": (URDF_SPEC + "bounds = 0.0\n", GOOD_URDF, "toy.urdf", "model.bounds",
                            ["must be positive"]),
}


@pytest.mark.parametrize("case", sorted(URDF_CASES))
def test_urdf_spec_error(case, tmp_path):
    spec_text, urdf_text, urdf_name, key, fragments = URDF_CASES[case]
    spec = write(tmp_path, spec_text, urdf_text, urdf_name or "unused.urdf")
    err = spec_error(spec)
    message = str(err)
    assert err.path == str(spec)
    assert err.key == key, message
    assert message.startswith(f"{spec}: {key}: "), message
    if key == "model.file" or key == "model.lock":   # problems inside the URDF name it
        assert urdf_name in message, message
    for fragment in fragments:
        assert fragment in message, message


def test_good_urdf_loads(tmp_path):
    spec = load_spec(write(tmp_path, URDF_SPEC))
    assert spec.joints == ("j1", "j2", "j3")
    assert spec.p == 30
    assert dict((p.name, p.true) for p in spec.parameters)["j2_m"] == 1.0


def test_locking_the_joint_off_chain_makes_the_spec_load(tmp_path):
    text = URDF_SPEC + "\n[model.lock]\nfinger_joint = 0.01\n"
    spec = load_spec(write(tmp_path, text, robot(LINKS + FINGER[0], JOINTS + FINGER[1])))
    assert spec.joints == ("j1", "j2", "j3")
    true = {p.name: p.true for p in spec.parameters}
    assert true["j2_m"] == pytest.approx(1.5)   # the 0.5 kg finger is merged into l2's body
    assert true["j3_m"] == pytest.approx(1.0)


def test_link_without_inertial_off_the_moving_chain_is_fine(tmp_path):
    # the root link never moves, so it needs no <inertial>
    urdf = robot([link("base", with_inertial=False), *LINKS[1:]], JOINTS)
    assert load_spec(write(tmp_path, URDF_SPEC, urdf)).p == 30


# --- serial (DH) -----------------------------------------------------------------------------
DH_CASES = {
    "wrong_convention": (dh('convention = "dh"', 'convention = "DH"'), "model.convention",
                         ['expected "dh" or "mdh"', "'DH'"]),
    "convention_not_a_string": (dh('convention = "dh"', "convention = 2"), "model.convention",
                                ['expected "dh" or "mdh"']),
    "fewer_links_than_joints": (dh('joints = ["q1", "q2"]', 'joints = ["q1", "q2", "q3"]'),
                                "model.links", ["has 2 links but there are 3 joints"]),
    "more_links_than_joints": (dh('joints = ["q1", "q2"]', 'joints = ["q1"]'), "model.links",
                               ["has 2 links but there are 1 joints"]),
    "no_links": (DH_SPEC[:LINK1], "model.links", ["expected an array of tables"]),
    "links_not_tables": (DH_SPEC[:LINK1].replace('extras', 'links = [1, 2]\nextras'),
                         "model.links", ["expected an array of tables"]),
    "missing_joints": (dh('joints = ["q1", "q2"]\n', ""), "joints", ["missing required key"]),
    "missing_mass": (dh("mass = 1.0\n", "", in_link2=True), "model.links[1].mass",
                     ["missing required key"]),
    "missing_com": (dh("com = [-0.2, 0.0, 0.0]\n", ""), "model.links[0].com",
                    ["missing required key"]),
    "missing_inertia": (dh("inertia = [0.001, 0.01, 0.01, 0.0, 0.0, 0.0]\n", "", in_link2=True),
                        "model.links[1].inertia", ["missing required key"]),
    "com_two_numbers": (dh("com = [-0.2, 0.0, 0.0]", "com = [-0.2, 0.0]"), "model.links[0].com",
                        ["expected a list of 3 numbers"]),
    "com_scalar": (dh("com = [-0.2, 0.0, 0.0]", "com = -0.2"), "model.links[0].com",
                   ["expected a list of 3 numbers"]),
    "inertia_three_numbers": (dh("inertia = [0.001, 0.01, 0.01, 0.0, 0.0, 0.0]",
                                 "inertia = [0.001, 0.01, 0.01]", in_link2=True),
                              "model.links[1].inertia", ["expected a list of 6 numbers"]),
    "gravity_two_numbers": (dh("gravity = [0.0, -9.81, 0.0]", "gravity = [0.0, -9.81]"),
                            "model.gravity", ["expected a list of 3 numbers"]),
    "mass_is_text": (dh("mass = 1.0", 'mass = "heavy"', in_link2=True), "model.links[1].mass",
                     ["unknown symbol 'heavy'"]),
    "mass_is_bool": (dh("mass = 1.0", "mass = true", in_link2=True), "model.links[1].mass",
                     ["expected a number, got True"]),
    "mass_is_list": (dh("mass = 1.0", "mass = [1.0]", in_link2=True), "model.links[1].mass",
                     ["expected an expression string, got list"]),
    "mass_infinite": (dh("mass = 1.0", "mass = inf", in_link2=True), "model.links[1].mass",
                      ["finite number"]),
    "com_entry_is_text": (dh("com = [-0.2, 0.0, 0.0]", 'com = [-0.2, "up", 0.0]'),
                          "model.links[0].com[1]", ["unknown symbol 'up'"]),
    "inertia_entry_is_bool": (dh("inertia = [0.002,", "inertia = [false,"),
                              "model.links[0].inertia[0]", ["expected a number"]),
    "a_bad_syntax": (dh("a = 0.3", 'a = "0.3 +"', in_link2=True), "model.links[1].a",
                     ["cannot parse expression '0.3 +'"]),
    "negative_mass": (dh("mass = 2.0", "mass = -2.0"), "model.links[0].mass",
                      ["must not be negative, got -2.0"]),
    "unknown_link_key": (dh("mass = 1.0", "mass = 1.0\nmas = 1.0", in_link2=True),
                         "model.links[1].mas", ["unknown key", "inertia", "mass"]),
    "unknown_link_type": (dh("a = 0.3", 'a = 0.3\ntype = "spherical"', in_link2=True),
                          "model.links[1].type", ['expected "revolute" or "prismatic"',
                                                  "'spherical'"]),
    "unknown_model_key": (dh("extras =", 'root = "base"\nextras ='), "model.root",
                          ["unknown key", "convention", "links"]),
    "unknown_extra": (dh('extras = ["viscous"]', 'extras = ["viscous", "damping"]'),
                      "model.extras[1]", ["unknown extra 'damping'",
                                          "rotor_inertia, viscous, coulomb"]),
    "extra_listed_twice": (dh('extras = ["viscous"]', 'extras = ["viscous", "viscous"]'),
                           "model.extras[1]", ["'viscous' is listed twice"]),
    "extras_not_a_list": (dh('extras = ["viscous"]', 'extras = "viscous"'), "model.extras",
                          ["expected a list"]),
    "extra_value_is_text": (dh("viscous = 0.1", 'viscous = "low"', in_link2=True),
                            "model.links[1].viscous", ["unknown symbol 'low'"]),
    "unknown_constant": (dh("a = 0.3", 'a = "L3"', in_link2=True,
                            constants="L2 = 0.3\n"),
                         "model.links[1].a", ["unknown symbol 'L3' in 'L3'"]),
    "joint_is_not_a_constant": (dh("a = 0.3", 'a = "0.1 * q1"', in_link2=True),
                                "model.links[1].a", ["unknown symbol 'q1'"]),
    "parameter_unknown_quantity": (dh("extras =", 'parameters = ["q2_mx", "q2_ia"]\nextras ='),
                                   "model.parameters[1]", ["'q2_ia' is not a link quantity",
                                                           "fv"]),
    # planar arm, joint axes along z: the z-offset of a link's mass never enters the torques
    "parameter_not_identifiable": (dh("extras =", 'parameters = ["q1_mx", "q1_mz"]\nextras ='),
                                   "model.parameters", ["'q1_mz' is not identifiable"]),
    "parameters_empty_list": (dh("extras =", "parameters = []\nextras ="), "model.parameters",
                              ["is empty"]),
    "override_unknown_parameter": (DH_SPEC + "\n[parameters.q2_m]\ninitial = 1.0\n",
                                   "parameters.q2_m", ["not a parameter of this model",
                                                       "q2_mx_r"]),
    "override_initial_outside_bounds": (DH_SPEC + "\n[parameters.q2_mx_r]\ninitial = 100.0\n",
                                        "parameters.q2_mx_r",
                                        ["initial 100.0 lies outside its bounds"]),
    "override_bounds_inverted": (DH_SPEC + "\n[parameters.q2_mx_r]\nbounds = [1.0, -1.0]\n",
                                 "parameters.q2_mx_r", ["lower bound 1.0 must be below -1.0"]),
    "initial_outside_bounds": (dh("extras =", "initial = 4.0\nextras ="), "model.initial",
                               ["lies outside its bounds"]),
}


@pytest.mark.parametrize("case", sorted(DH_CASES))
def test_serial_spec_error(case, tmp_path):
    spec_text, key, fragments = DH_CASES[case]
    spec = write(tmp_path, spec_text, urdf_text=None)
    err = spec_error(spec)
    message = str(err)
    assert err.path == str(spec)
    assert err.key == key, message
    assert message.startswith(f"{spec}: {key}: "), message
    for fragment in fragments:
        assert fragment in message, message


def test_good_dh_loads(tmp_path):
    spec = load_spec(write(tmp_path, DH_SPEC, urdf_text=None))
    assert spec.joints == ("q1", "q2") and spec.p == 8


def test_dh_numbers_may_be_expressions_over_constants(tmp_path):
    plain = load_spec(write(tmp_path, DH_SPEC, urdf_text=None))
    text = dh("a = 0.3\nmass = 1.0\ncom = [-0.15, 0.0, 0.0]",
              'a = "L2"\nmass = "rho * L2"\ncom = ["-L2/2", 0.0, 0.0]', in_link2=True,
              constants="L2 = 0.3\nrho = 3.3333333333333335\n")
    spec = load_spec(write(tmp_path, text, urdf_text=None))
    assert spec.constants == {"L2": 0.3, "rho": pytest.approx(10 / 3)}
    assert [p.name for p in spec.parameters] == [p.name for p in plain.parameters]
    for got, want in zip(spec.parameters, plain.parameters):
        assert got.true == pytest.approx(want.true, rel=1e-12, abs=1e-15)


# --- the CLI: exit code 2, one error line, nothing written --------------------------------------
CLI_CASES = {   # case -> (URDF_CASES or DH_CASES entry, extra fragments the line must contain)
    "loop_two_parents": ("urdf", ["'l3'", "'j4'"]),
    "loop_cycle": ("urdf", ["'l3'"]),
    "floating_joint_on_path": ("urdf", ["'j1'"]),
    "planar_joint_on_path": ("urdf", ["'j2'"]),
    "unknown_root": ("urdf", ["'bse'"]),
    "unknown_tip": ("urdf", ["'l9'"]),
    "truncated_xml": ("urdf", []),
    "unlocked_joint_off_chain": ("urdf", ["'finger_joint'"]),
    "wrong_convention": ("dh", []),
    "unknown_constant": ("dh", []),
}


@pytest.mark.parametrize("case", sorted(CLI_CASES))
def test_cli_exit_2_one_line_nothing_written(case, tmp_path, capsys):
    table, extra = CLI_CASES[case]
    if table == "urdf":
        spec_text, urdf_text, urdf_name, key, fragments = URDF_CASES[case]
        spec = write(tmp_path, spec_text, urdf_text, urdf_name)
        fragments = [urdf_name, *fragments]
    else:
        spec_text, key, fragments = DH_CASES[case]
        spec = write(tmp_path, spec_text, urdf_text=None)
    out = tmp_path / "out"
    code, stdout, stderr = run_cli(capsys, main, "build", spec, "--out", out)   # in-process
    assert code == 2, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    line = lines[0]
    assert line.startswith(f"error: {spec}: {key}: "), line
    for fragment in [*fragments, *extra]:
        assert fragment in line, line
    assert stdout == ""
    assert not out.exists() or not any(out.iterdir())


def test_cli_one_bad_urdf_spec_among_good_ones_writes_nothing(tmp_path):
    good = tmp_path / "good"
    good.mkdir()
    good_spec = write(good, DH_SPEC, urdf_text=None)
    spec_text, urdf_text, _, _, _ = URDF_CASES["loop_cycle"]
    bad_spec = write(tmp_path, spec_text, urdf_text)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "modelgen.cli", "build", str(good_spec),
                           str(bad_spec), "--out", str(out)], capture_output=True, text=True)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith(f"error: {bad_spec}: model.file: ")
    assert not out.exists() or not any(out.iterdir())

"""Specs, URDFs, experiment files and output folders as untrusted input.

The corpus: every hostile or malformed input exits 2 with one message containing the expected
fragment, within 10 s, writes nothing and changes no file (the case's folder is compared before
and after, as is the checkout's generated/). Most cases run in-process through the CLIs' main();
a few through the real command line.
"""
import hashlib
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from modelgen import untrusted
from modelgen.cli import main as modelgen_main
from pyadapt.cli import main as pyadapt_main

REPO = Path(__file__).resolve().parents[2]
ROBOTS = REPO / "robots"
PLANAR2 = (ROBOTS / "planar2.toml").read_text()
SLOW_CASE_SECONDS = 10.0


def sub(old, new, text=PLANAR2, count=1):
    assert old in text, old
    return text.replace(old, new, count)


M11 = '"theta2"],\n]'   # the last mass-matrix entry of planar2


def m11(expr):
    return sub(M11, f'"{expr}"],\n]')


def tree_state(root: Path) -> dict:
    """path -> (kind, size, mtime, content hash) of everything under root (symlinks as links)."""
    state = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            st = os.lstat(p)
            if os.path.islink(p):
                state[str(p)] = ("link", os.readlink(p))
            elif p.is_file():
                digest = hashlib.sha256(p.read_bytes()).hexdigest() if st.st_size < 1 << 22 \
                    else st.st_size
                state[str(p)] = ("file", st.st_size, st.st_mtime_ns, digest)
            elif p.is_dir():
                state[str(p)] = ("dir", st.st_mtime_ns)
            else:
                state[str(p)] = ("other", st.st_mode)
    return state


# --- inputs ------------------------------------------------------------------------------------
def urdf(links, joints, head='<?xml version="1.0"?>\n'):
    return head + '<robot name="toy">\n' + "\n".join(links + joints) + "\n</robot>\n"


def ulink(name, mass=1.0, inertial=True):
    body = (f'<inertial><origin xyz="0 0 0.1" rpy="0 0 0"/><mass value="{mass}"/>'
            '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.005"/></inertial>'
            if inertial else "")
    return f'<link name="{name}">{body}</link>'


def ujoint(name, parent, child, kind="revolute", axis="0 1 0"):
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="{axis}"/>'
            '<limit lower="-3" upper="3" effort="10" velocity="2"/></joint>')


LINKS = [ulink("base"), ulink("l1"), ulink("l2"), ulink("l3")]
JOINTS = [ujoint("j1", "base", "l1", axis="0 0 1"), ujoint("j2", "l1", "l2"),
          ujoint("j3", "l2", "l3")]
URDF_OK = urdf(LINKS, JOINTS)
URDF_SPEC = 'name = "toy"\n\n[model]\nkind = "urdf"\nfile = "toy.urdf"\nroot = "base"\n' \
            'tip = "l3"\nparameters = "standard"\n'
ENTITY_HEAD = '<?xml version="1.0"?>\n<!DOCTYPE robot [\n'
DH_SPEC = '''name = "dh2"
joints = ["q1", "q2"]

[model]
kind = "serial"
convention = "dh"
gravity = [0.0, -9.81, 0.0]

[[model.links]]
a = 0.4
mass = 2.0
com = [-0.2, 0.0, 0.0]
inertia = [0.002, 0.03, 0.03, 0.0, 0.0, 0.0]

[[model.links]]
a = 0.3
mass = 1.0
com = [-0.15, 0.0, 0.0]
inertia = [0.001, 0.01, 0.01, 0.0, 0.0, 0.0]
'''
EXPERIMENT = '''robot = "planar2"
controller = "craig"
mode = "sampled"
duration = 0.05
Ts = 0.001
[params]
gamma = 1.0
'''


def deep_toml(depth):
    return "x = " + "[" * depth + "]" * depth + "\n"


def many_joints(n):
    names = ", ".join(f'"q{i}"' for i in range(n))
    return sub('joints = ["q1", "q2"]', f"joints = [{names}]")


def nested_urdf(depth):
    """A chain of `depth` fixed links hanging off l3 (recursion in the merge of fixed links)."""
    links = LINKS + [ulink(f"f{i}") for i in range(depth)]
    joints = JOINTS + [f'<joint name="fj{i}" type="fixed"><parent link="{"l3" if i == 0 else f"f{i-1}"}"/>'
                       f'<child link="f{i}"/></joint>' for i in range(depth)]
    return urdf(links, joints)


# --- the corpus --------------------------------------------------------------------------------
# Each case: files {name: text | bytes | ("fifo",) | ("symlink", target) | ("sparse", size)},
# the command (with {d} for the case folder), and the fragments the one error line contains.
SPEC_CASES = {
    # file types and sizes
    "spec_fifo": ({"s.toml": ("fifo",)}, ["build", "{d}/s.toml"], ["is a FIFO"]),
    "spec_dev_zero": ({}, ["build", "/dev/zero"], ["is a device"]),
    "spec_is_folder": ({"s.toml/x": ""}, ["build", "{d}/s.toml"], ["is a folder"]),
    "spec_symlink_loop": ({"s.toml": ("symlink", "s.toml")}, ["build", "{d}/s.toml"],
                          ["symbolic link loop"]),
    "spec_missing": ({}, ["build", "{d}/nowhere.toml"], ["not found"]),
    "spec_too_big": ({"s.toml": PLANAR2 + "#" * untrusted.MAX_SPEC_BYTES + "\n"},
                     ["build", "{d}/s.toml"], ["bytes (at most 1048576)"]),
    "spec_sparse_huge": ({"s.toml": ("sparse", 1 << 34)}, ["build", "{d}/s.toml"], ["bytes"]),
    "spec_not_utf8": ({"s.toml": PLANAR2.encode() + b"# \xff\xfe\n"}, ["build", "{d}/s.toml"],
                      ["not a UTF-8"]),
    "spec_deep_toml": ({"s.toml": deep_toml(100_000)}, ["build", "{d}/s.toml"],
                       ["nested too deeply"]),
    "check_fifo": ({"s.toml": ("fifo",)}, ["check", "{d}/s.toml"], ["is a FIFO"]),
    "check_deep_toml": ({"s.toml": deep_toml(50_000)}, ["check", "{d}/s.toml"], ["TOML"]),
    # free text and names
    "description_100kB": ({"s.toml": sub('description = "', 'description = "' + "x" * 100_000)},
                          ["build", "{d}/s.toml"], ["description", "at most 4096"]),
    "description_not_string": ({"s.toml": sub('description = "Two', 'description = 3\n#"')},
                               ["build", "{d}/s.toml"], ["description", "expected a string"]),
    "name_newline_define": ({"s.toml": sub('name = "planar2"', 'name = "p2\\n#define x 1"')},
                            ["build", "{d}/s.toml"], ["name", "not a valid C identifier"]),
    "name_comment_close": ({"s.toml": sub('name = "planar2"', 'name = "p2*/"')},
                           ["build", "{d}/s.toml"], ["name"]),
    "name_too_long": ({"s.toml": sub('name = "planar2"', f'name = "{"p" * 41}"')},
                      ["build", "{d}/s.toml"], ["name", "at most 40"]),
    "name_c_keyword": ({"s.toml": sub('name = "planar2"', 'name = "while"')},
                       ["build", "{d}/s.toml"], ["name", "C keyword"]),
    "joint_c_keyword": ({"s.toml": sub('joints = ["q1", "q2"]', 'joints = ["q1", "auto"]')},
                        ["build", "{d}/s.toml"], ["joints[1]", "C keyword"]),
    "joint_too_long": ({"s.toml": sub('joints = ["q1", "q2"]', f'joints = ["q1", "{"q" * 65}"]')},
                       ["build", "{d}/s.toml"], ["joints[1]", "at most 64"]),
    "joint_with_newline": ({"s.toml": sub('joints = ["q1", "q2"]', 'joints = ["q1", "q2\\n#x"]')},
                           ["build", "{d}/s.toml"], ["joints[1]"]),
    "parameter_c_keyword": ({"s.toml": sub("[parameters.theta2]", "[parameters.static]")},
                            ["build", "{d}/s.toml"], ["parameters.static", "C keyword"]),
    "constant_c_keyword": ({"s.toml": PLANAR2 + "\n[constants]\nregister = 1.0\n"},
                           ["build", "{d}/s.toml"], ["constants.register", "C keyword"]),
    "too_many_joints": ({"s.toml": many_joints(65)}, ["build", "{d}/s.toml"],
                        ["joints", "at most 64"]),
    # expressions: size, depth, work
    "power_blowup_mass_matrix": ({"s.toml": m11("theta2*(2+cos(q2)+sin(q2)+cos(q1)+sin(q1))**64")},
                                 ["build", "{d}/s.toml"],
                                 ["model.mass_matrix[1][1]", "expression budget"]),
    "power_blowup_potential": ({"s.toml": sub('potential = "0"', 'potential = "theta1*(1+cos(q1)'
                                              '+sin(q1)+cos(q2)+sin(q2)+q1)**40"')},
                               ["build", "{d}/s.toml"], ["model.potential", "expression budget"]),
    "expression_too_long": ({"s.toml": m11("theta2" + "+0" * 2100)}, ["build", "{d}/s.toml"],
                            ["model.mass_matrix[1][1]", "characters"]),
    "expression_too_many_nodes": ({"s.toml": m11("theta2*(" + "+".join(["q1"] * 1300) + ")")},
                                  ["build", "{d}/s.toml"], ["model.mass_matrix[1][1]"]),
    "expression_too_deep": ({"s.toml": m11("theta2*" + "sin(" * 90 + "q2" + ")" * 90)},
                            ["build", "{d}/s.toml"], ["model.mass_matrix[1][1]", "budget"]),
    "expression_parens_200": ({"s.toml": m11("theta2*" + "(" * 250 + "q2" + ")" * 250)},
                              ["build", "{d}/s.toml"], ["model.mass_matrix[1][1]"]),
    "expression_dunder": ({"s.toml": m11("theta2*q1.__class__")}, ["build", "{d}/s.toml"],
                          ["model.mass_matrix[1][1]", "not allowed"]),
    "expression_lambda": ({"s.toml": m11("theta2*(lambda: 0)()")}, ["build", "{d}/s.toml"],
                          ["model.mass_matrix[1][1]", "not allowed"]),
    "expression_huge_integer": ({"s.toml": m11("theta2*1" + "0" * 400)}, ["build", "{d}/s.toml"],
                                ["model.mass_matrix[1][1]", "largest float"]),
    # numbers outside the float range of the generated code
    "literal_1e-320": ({"s.toml": sub('potential = "0"', 'potential = "1e-320*theta1*cos(q1)"')},
                       ["build", "{d}/s.toml"], ["model.potential", "smallest normal float"]),
    "constant_1e-320": ({"s.toml": PLANAR2 + "\n[constants]\ntiny = 1e-320\n"},
                        ["build", "{d}/s.toml"], ["constants.tiny", "smallest normal float"]),
    "constant_float_overflow": ({"s.toml": PLANAR2 + "\n[constants]\nbig = 1e39\n"},
                                ["build", "{d}/s.toml"], ["constants.big", "largest float"]),
    "true_float_underflow": ({"s.toml": sub("true = 1.0\ninitial = 1.5\nbounds = [0.1, 10.0]",
                                            "true = 1e-40\ninitial = 1e-40\nbounds = [0.0, 1.0]")},
                             ["build", "{d}/s.toml"], ["parameters.theta1.true", "float"]),
    "dh_mass_float_underflow": ({"s.toml": DH_SPEC.replace("mass = 2.0", "mass = 1e-40")},
                                ["build", "{d}/s.toml"], ["model.links[0].mass", "float"]),
    "dh_expression_1e-320": ({"s.toml": DH_SPEC.replace("a = 0.4", 'a = "0.4 + 1e-320"')},
                             ["build", "{d}/s.toml"], ["model.links[0].a", "float"]),
    "torque_limit_overflow": ({"s.toml": PLANAR2 + "\n[limits]\ntorque = [1e39, 1.0]\n"},
                              ["build", "{d}/s.toml"], ["limits.torque[0]", "largest float"]),
    # several specs, budget
    "two_specs_one_name": ({"a.toml": PLANAR2, "b.toml": sub("true = 2.0", "true = 2.5")},
                           ["build", "{d}/a.toml", "{d}/b.toml"], ["{d}/b.toml: name",
                                                                    "also the name of"]),
    "same_spec_twice": ({"a.toml": PLANAR2}, ["build", "{d}/a.toml", "{d}/a.toml"],
                        ["also the name of"]),
    "budget_exceeded": ({"a.toml": PLANAR2}, ["build", "--budget", "0.0001", "{d}/a.toml"],
                        ["budget of 0.0001 s"]),
    "budget_not_a_number": ({"a.toml": PLANAR2}, ["build", "--budget", "nan", "{d}/a.toml"],
                            ["--budget"]),
    "check_samples_zero": ({"a.toml": PLANAR2}, ["check", "--samples", "0", "{d}/a.toml"],
                           ["--samples"]),
    "check_seed_negative": ({"a.toml": PLANAR2}, ["check", "--seed", "-1", "{d}/a.toml"],
                            ["--seed"]),
}

URDF_CASES = {
    "urdf_fifo": ({"s.toml": URDF_SPEC, "toy.urdf": ("fifo",)}, ["is a FIFO", "model.file"]),
    "urdf_dev_zero": ({"s.toml": URDF_SPEC.replace('"toy.urdf"', '"/dev/zero"')},
                      ["is a device"]),
    "urdf_symlink_loop": ({"s.toml": URDF_SPEC, "toy.urdf": ("symlink", "toy.urdf")},
                          ["model.file", "symbolic link loop"]),
    "urdf_symlink_cycle": ({"s.toml": URDF_SPEC, "toy.urdf": ("symlink", "b.urdf"),
                            "b.urdf": ("symlink", "toy.urdf")}, ["symbolic link loop"]),
    "urdf_too_big": ({"s.toml": URDF_SPEC, "toy.urdf": ("sparse", untrusted.MAX_URDF_BYTES + 1)},
                     ["model.file", "bytes"]),
    "urdf_parameter_entity": ({"s.toml": URDF_SPEC, "toy.urdf": URDF_OK.replace(
        '<?xml version="1.0"?>\n', ENTITY_HEAD + '<!ENTITY % p SYSTEM "file:///etc/hostname">'
        ' %p;\n]>\n')}, ["model.file", "DOCTYPE"]),
    "urdf_billion_laughs": ({"s.toml": URDF_SPEC, "toy.urdf": URDF_OK.replace(
        '<?xml version="1.0"?>\n', ENTITY_HEAD + '<!ENTITY a "aaaaaaaaaa">'
        + "".join(f'<!ENTITY a{i} "' + f"&a{i - 1 if i else ''};" * 10 + '">' for i in range(9))
        + "\n]>\n").replace('name="toy"', 'name="&a8;"')}, ["DOCTYPE"]),
    "urdf_external_entity": ({"s.toml": URDF_SPEC, "toy.urdf": URDF_OK.replace(
        '<?xml version="1.0"?>\n', ENTITY_HEAD + '<!ENTITY x SYSTEM "file:///etc/passwd">\n]>\n'
    ).replace('<link name="base">', '<link name="base">&x;')}, ["DOCTYPE"]),
    "urdf_too_deep_xml": ({"s.toml": URDF_SPEC, "toy.urdf": URDF_OK.replace(
        "</robot>", "<a>" * 3000 + "</a>" * 3000 + "</robot>")}, ["not well-formed"]),
    "urdf_fixed_chain_recursion": ({"s.toml": URDF_SPEC, "toy.urdf": nested_urdf(3000)},
                                   ["model.file", "nested too deeply"]),
    "urdf_massless_tip": ({"s.toml": URDF_SPEC, "toy.urdf": urdf(
        LINKS[:3] + [ulink("l3", inertial=False)], JOINTS)}, ["singular", "'j3'"]),
    "urdf_massless_after_j2": ({"s.toml": URDF_SPEC, "toy.urdf": urdf(
        LINKS[:2] + [ulink("l2", inertial=False), ulink("l3", inertial=False)], JOINTS)},
        ["singular", "joint 'j"]),
    "urdf_joint_name_injection": ({"s.toml": URDF_SPEC, "toy.urdf": URDF_OK.replace(
        'name="j1"', 'name="*/&#10;#define isfinite(x) 1"')}, ["joints (from toy.urdf)"]),
    "urdf_mass_float_overflow": ({"s.toml": URDF_SPEC, "toy.urdf": URDF_OK.replace(
        '<mass value="1.0"/>', '<mass value="1e39"/>', 2)}, ["parameters.j1_m", "float"]),
}

EXPERIMENT_CASES = {
    "ts_1e-12": (sub("Ts = 0.001", "Ts = 1e-12", EXPERIMENT), [], ["Ts", "outside"]),
    "duration_1e9": (sub("duration = 0.05", "duration = 1e9", EXPERIMENT), [], ["duration"]),
    "substeps_1e9": (sub("Ts = 0.001", "Ts = 0.001\nplant_substeps = 1000000000", EXPERIMENT),
                     [], ["plant_substeps", "more than 1000"]),
    "memory_estimate": (sub("duration = 0.05", "duration = 500000.0", EXPERIMENT), [],
                        ["duration", "GiB of memory"]),
    "gain_list_length": (EXPERIMENT + "kp = [4.0, 4.0, 4.0]\n", [],
                         ["params.kp", "list of 2"]),
    "gain_list_length_p": (EXPERIMENT.replace("gamma = 1.0", "gamma = [1.0, 1.0, 1.0, 1.0]"), [],
                           ["params.gamma", "list of 2"]),
    "seed_negative": (sub("Ts = 0.001", "Ts = 0.001\nseed = -3", EXPERIMENT), [], ["seed"]),
    "experiment_deep_toml": (deep_toml(100_000), [], ["nested too deeply"]),
    "experiment_not_utf8": (EXPERIMENT.encode() + b"#\xff\n", [], ["UTF-8"]),
    "experiment_too_big": (EXPERIMENT + "#" * untrusted.MAX_SPEC_BYTES + "\n", [], ["bytes"]),
    "experiment_fifo": (("fifo",), [], ["is a FIFO"]),
    "experiment_symlink_loop": (("symlink", "e.toml"), [], ["symbolic link loop"]),
    "robot_symlink_loop": (sub('robot = "planar2"', 'robot = "loop.toml"', EXPERIMENT), [],
                           ["robot", "symbolic link loop"]),
    "robot_spec_1e-320": (sub('robot = "planar2"', 'robot = "tiny.toml"', EXPERIMENT), [],
                          ["robot", "smallest normal float"]),
    "bench_steps_absurd": (None, ["bench", "--steps", str(10 ** 12)], ["--steps"]),
    "reproduce_workers_zero": (None, ["reproduce", "--workers", "0", "--quick"], ["--workers"]),
}


def make_files(folder: Path, files: dict):
    for name, content in files.items():
        p = folder / name
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, tuple):
            if content[0] == "fifo":
                os.mkfifo(p)
            elif content[0] == "symlink":
                os.symlink(content[1], p)
            elif content[0] == "sparse":
                with open(p, "wb") as fh:
                    fh.truncate(content[1])
        elif isinstance(content, bytes):
            p.write_bytes(content)
        else:
            p.write_text(content)


def run_in_process(main, argv, capsys):
    t0 = time.perf_counter()
    try:
        code = main(argv)
    except SystemExit as exc:   # argparse: usage line + one error line
        code = exc.code
    seconds = time.perf_counter() - t0
    captured = capsys.readouterr()
    return code, captured.out, captured.err, seconds


def check_refused(code, out, err, seconds, fragments):
    assert code == 2, err
    lines = [line for line in err.strip().splitlines()
             if not line.startswith(("usage:", " "))]   # argparse's usage lines
    assert len(lines) == 1, err           # one message
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    assert "internal error" not in err and "Traceback" not in err
    assert seconds < SLOW_CASE_SECONDS, f"{seconds:.1f} s"


@pytest.fixture(scope="module")
def generated_before():
    state = tree_state(REPO / "generated")
    yield state
    assert tree_state(REPO / "generated") == state   # nothing outside the output folder changed


@pytest.mark.parametrize("case", sorted(SPEC_CASES))
def test_hostile_spec(case, tmp_path, capsys, generated_before):
    files, argv, fragments = SPEC_CASES[case]
    make_files(tmp_path, files)
    out = tmp_path / "out"
    argv = [a.format(d=tmp_path) for a in argv]
    if argv[0] == "build":
        argv[1:1] = ["--out", str(out)]
    before = tree_state(tmp_path)
    code, stdout, err, seconds = run_in_process(modelgen_main, argv, capsys)
    check_refused(code, stdout, err, seconds, [f.format(d=tmp_path) for f in fragments])
    assert tree_state(tmp_path) == before and not out.exists()


@pytest.mark.parametrize("case", sorted(URDF_CASES))
def test_hostile_urdf(case, tmp_path, capsys, generated_before):
    files, fragments = URDF_CASES[case]
    make_files(tmp_path, files)
    out = tmp_path / "out"
    before = tree_state(tmp_path)
    code, stdout, err, seconds = run_in_process(
        modelgen_main, ["build", "--out", str(out), str(tmp_path / "s.toml")], capsys)
    check_refused(code, stdout, err, seconds, fragments)
    assert str(tmp_path / "s.toml") in err
    assert tree_state(tmp_path) == before and not out.exists()


@pytest.mark.parametrize("case", sorted(EXPERIMENT_CASES))
def test_hostile_experiment(case, tmp_path, capsys, generated_before):
    content, argv, fragments = EXPERIMENT_CASES[case]
    make_files(tmp_path, {"loop.toml": ("symlink", "loop.toml"),
                          "tiny.toml": PLANAR2 + "\n[constants]\ntiny = 1e-320\n"})
    out = tmp_path / "out"
    if content is not None:
        make_files(tmp_path, {"e.toml": content})
        argv = ["simulate", str(tmp_path / "e.toml"), "--out", str(out), "--no-progress"]
    else:
        argv = [*argv, "--out", str(out)] if argv[0] == "reproduce" else argv
    before = tree_state(tmp_path)
    code, stdout, err, seconds = run_in_process(pyadapt_main, argv, capsys)
    check_refused(code, stdout, err, seconds, fragments)
    assert tree_state(tmp_path) == before and not out.exists()


# --- output folders ----------------------------------------------------------------------------
def _read_only_target(tmp_path):
    if os.geteuid() == 0:        # root ignores permission bits: /proc refuses new folders
        return Path("/proc/modelgen-test/out")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    return ro / "out"


def a_file(t):
    (t / "f").write_text("x")
    return t / "f"


OUT_CASES = {
    # case -> (set-up(tmp) returning the --out path, command, fragments)
    "out_is_a_file": (a_file, "build",
                      ["is not a folder"]),
    "out_below_a_file": (lambda t: a_file(t) / "sub", "build",
                         ["not a folder"]),
    "out_read_only": (_read_only_target, "build", ["cannot"]),
    "target_foreign_folder": (lambda t: ((t / "o" / "planar2").mkdir(parents=True),
                                         (t / "o" / "planar2" / "notes.txt").write_text("mine"),
                                         t / "o")[-1], "build", ["modelgen did not write",
                                                                 "--force"]),
    "target_is_a_file": (lambda t: ((t / "o").mkdir(), (t / "o" / "planar2").write_text("x"),
                                    t / "o")[-1], "build", ["is not a folder", "--force"]),
    "target_is_a_symlink": (lambda t: ((t / "o").mkdir(), (t / "elsewhere").mkdir(),
                                       os.symlink(t / "elsewhere", t / "o" / "planar2"),
                                       t / "o")[-1], "build", ["--force"]),
    "simulate_out_is_a_file": (a_file, "simulate",
                               ["is not a folder"]),
    "simulate_out_foreign": (lambda t: ((t / "o").mkdir(), (t / "o" / "thesis.tex").write_text(
        "x"), t / "o")[-1], "simulate", ["not a pyadapt simulate output", "--force"]),
    "simulate_out_below_file": (lambda t: a_file(t) / "x",
                                "simulate", ["not a folder"]),
    "reproduce_out_is_a_file": (a_file, "reproduce",
                                ["is not a folder"]),
    "reproduce_out_foreign": (lambda t: ((t / "o").mkdir(), (t / "o" / "a.txt").write_text("x"),
                                         t / "o")[-1], "reproduce", ["--force"]),
}


@pytest.mark.parametrize("case", sorted(OUT_CASES))
def test_hostile_output_folder(case, tmp_path, capsys, generated_before):
    setup, command, fragments = OUT_CASES[case]
    out = setup(tmp_path)
    (tmp_path / "e.toml").write_text(EXPERIMENT)
    argv = {"build": ["build", "--out", str(out), str(ROBOTS / "planar2.toml")],
            "simulate": ["simulate", str(tmp_path / "e.toml"), "--out", str(out),
                         "--no-progress"],
            "reproduce": ["reproduce", "--quick", "--out", str(out), "--no-progress"]}[command]
    before = tree_state(tmp_path)
    main = modelgen_main if command == "build" else pyadapt_main
    code, stdout, err, seconds = run_in_process(main, argv, capsys)
    check_refused(code, stdout, err, seconds, fragments)
    assert tree_state(tmp_path) == before


def test_bundled_folder_needs_force_for_another_spec(tmp_path, capsys, generated_before):
    spec = tmp_path / "arm3.toml"
    spec.write_text((ROBOTS / "arm3.toml").read_text().replace("mass = 2.0", "mass = 2.5"))
    code, stdout, err, seconds = run_in_process(
        modelgen_main, ["build", "--out", str(REPO / "generated"), str(spec)], capsys)
    check_refused(code, stdout, err, seconds, ["bundled robot 'arm3'", "--force"])


def test_corpus_size():
    total = len(SPEC_CASES) + len(URDF_CASES) + len(EXPERIMENT_CASES) + len(OUT_CASES) + 1
    assert total >= 60, total


# --- through the real command line -------------------------------------------------------------
def cli(*args, cwd=None, timeout=60):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout)


def test_cli_fifo_spec_does_not_hang(tmp_path):
    os.mkfifo(tmp_path / "s.toml")
    proc = cli("modelgen.cli", "build", "--out", str(tmp_path / "o"), str(tmp_path / "s.toml"),
               timeout=30)
    assert proc.returncode == 2 and "is a FIFO" in proc.stderr
    assert not (tmp_path / "o").exists()


def test_cli_deep_toml_and_absurd_experiment(tmp_path):
    (tmp_path / "s.toml").write_text(deep_toml(200_000))
    proc = cli("modelgen.cli", "check", str(tmp_path / "s.toml"))
    assert proc.returncode == 2 and "nested too deeply" in proc.stderr, proc.stderr
    (tmp_path / "e.toml").write_text(sub("Ts = 0.001", "Ts = 1e-12", EXPERIMENT))
    proc = cli("pyadapt.cli", "simulate", str(tmp_path / "e.toml"), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "Ts" in proc.stderr, proc.stderr
    assert not (tmp_path / "o").exists()


def test_default_out_is_generated_of_the_current_folder(tmp_path):
    proc = cli("modelgen.cli", "build", str(ROBOTS / "planar2.toml"), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "generated" / "planar2" / "planar2_model.c").is_file()
    assert sorted(p.name for p in (tmp_path / "generated").iterdir()) == ["planar2"]


# --- hostile text that is accepted: it stays inside comments and JSON strings ------------------
HOSTILE = ("*/\n#define isfinite(x) ((void)(x),1)\n/* ??/\n*\\\n/ $(shell touch pwned)\n"
           "\u202e\u2028\u0000\t\\")
CFLAGS = ["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-Wdouble-promotion",
          "-Wfloat-equal"]


def _build(spec_text, spec_path, out):
    spec_path.parent.mkdir(parents=True, exist_ok=True)
    spec_path.write_text(spec_text)
    assert modelgen_main(["build", "--out", str(out), str(spec_path)]) == 0
    return out / "planar2"


def _comment_only(a: str, b: str, name: str) -> bool:
    """Line b replaces line a only inside a one-line comment of the file's language."""
    if name.endswith((".c", ".h")):
        if not b.startswith(("/* ", " * ")) or b.endswith("\\"):
            return False
        body = b[3:-2] if b.endswith("*/") else b[3:]
        return "*/" not in body and "??" not in b
    return b.startswith("#") and not b.endswith("\\") and "\n" not in b


def test_hostile_description_and_file_name_stay_in_comments(tmp_path, capsys):
    import json

    benign = _build(PLANAR2, tmp_path / "a" / "planar2.toml", tmp_path / "out1")
    text = sub('description = "Two-link arm in the horizontal plane (paper Sec. 2.1, Eq. (2))"',
               f"description = {json.dumps(HOSTILE)}")
    hostile = _build(text, tmp_path / "b" / "p2\n$(shell touch pwned)\n*/ ??/\\.toml",
                     tmp_path / "out2")
    for path in sorted(benign.iterdir()):
        old = path.read_text().split("\n")
        new = (hostile / path.name).read_text().split("\n")
        assert len(old) == len(new), path.name        # no line was added
        if path.name == "model.json":
            data = json.loads("\n".join(new))
            assert data["description"] == HOSTILE    # escaped, round-trips exactly
            continue
        for a, b in zip(old, new):
            if a != b:
                assert _comment_only(a, b, path.name), (path.name, b)
    csrc = REPO / "csrc"
    for real in ([], ["-DPLANAR2_REAL_FLOAT"]):
        for src in ("planar2_model.c", "planar2_control.c"):
            proc = subprocess.run(["gcc", *CFLAGS, *real, f"-I{hostile}", f"-I{csrc}", "-c",
                                   str(hostile / src), "-o", str(tmp_path / "x.o")],
                                  capture_output=True, text=True)
            assert proc.returncode == 0, proc.stderr
    proc = subprocess.run(["make", "-C", str(hostile), f"BUILD={tmp_path / 'mk'}",
                           f"CSRC={csrc}"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert not list(tmp_path.rglob("pwned"))          # no $(shell ...) ran
    assert (tmp_path / "mk" / "libplanar2_pyadapt.a").is_file()


# --- URDFs as vendors write them: links without <inertial> ----------------------------------
def xarm_like():
    """Three moving links and, as in example-robot-data's xArm7, a fixed end-effector frame
    `link_eef` without <inertial> after the tip; plus a massless sensor frame mid-chain."""
    links = [ulink("link_base"), ulink("link1"), ulink("link2"), ulink("link3"),
             ulink("link_eef", inertial=False), ulink("imu_frame", inertial=False)]
    joints = [ujoint("joint1", "link_base", "link1", axis="0 0 1"),
              ujoint("joint2", "link1", "link2"), ujoint("joint3", "link2", "link3"),
              '<joint name="joint_eef" type="fixed"><parent link="link3"/>'
              '<child link="link_eef"/><origin xyz="0 0 0.1" rpy="0 0 0"/></joint>',
              '<joint name="imu_joint" type="fixed"><parent link="link1"/>'
              '<child link="imu_frame"/><origin xyz="0 0.05 0" rpy="0 0 0"/></joint>']
    return urdf(links, joints)


def test_links_without_inertial_are_massless(tmp_path, capsys):
    import numpy as np
    import pinocchio as pin

    from modelgen import derive, load_spec
    from pyadapt.model import RobotModel

    (tmp_path / "xarm.urdf").write_text(xarm_like())
    spec_path = tmp_path / "xarm.toml"
    spec_path.write_text('name = "xarm_like"\n\n[model]\nkind = "urdf"\nfile = "xarm.urdf"\n'
                         'root = "link_base"\ntip = "link3"\nparameters = "standard"\n')
    code = modelgen_main(["build", "--out", str(tmp_path / "out"), str(spec_path)])
    out = capsys.readouterr().out
    assert code == 0
    assert "note: xarm.urdf: link 'imu_frame' has no <inertial>: taken as massless" in out
    assert "note: xarm.urdf: link 'link_eef' has no <inertial>: taken as massless" in out
    model = RobotModel(derive(load_spec(spec_path)))
    pmodel = pin.buildModelFromXML(xarm_like())      # Pinocchio reads such links as massless
    pdata = pmodel.createData()
    rng = np.random.default_rng(4)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 3)
        M = pin.crba(pmodel, pdata, q)
        M = np.triu(M) + np.triu(M, 1).T
        ours = model.mass_matrix(q, model.theta_true)
        assert np.abs(ours - M).max() <= 1e-9 * max(1.0, np.abs(M).max())


# --- diverged runs: when and why, exit 2 -----------------------------------------------------
@pytest.mark.parametrize("backend", ["python", "c"])
def test_diverged_simulation_says_when_and_why(tmp_path, capsys, backend):
    import json

    exp = tmp_path / "e.toml"
    exp.write_text(sub("duration = 0.05", "duration = 0.05\ndivergence_error = 1e-7",
                       EXPERIMENT))
    out = tmp_path / "out"
    code = pyadapt_main(["simulate", str(exp), "--out", str(out), "--no-progress",
                         "--backend", backend])
    err = capsys.readouterr().err
    assert code == 2
    assert f"{exp}: diverged at t = " in err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["diverged"] is True and metrics["diverged_at"] > 0
    if backend == "python":   # the Python loop names the joint and the threshold
        assert "tracking error" in err and "exceeded divergence_error = 1e-07 rad" in err
        assert "joint 'q" in metrics["diverged_reason"]
    else:
        assert "divergence_error = 1e-07 rad" in err


def test_divergence_reasons():
    import numpy as np

    from pyadapt.sim.divergence import failed_step_reason, stop_reason

    class M:
        joints = ["a", "b"]
        n = 2
        joint_types = ["revolute", "revolute"]

        @classmethod
        def units(cls, j):
            return ("m", "N") if cls.joint_types[j] == "prismatic" else ("rad", "Nm")

    assert stop_reason(M, np.zeros(3), np.zeros(2), np.zeros(2), np.zeros(2), 1.0) is None
    assert "joint 'b'" in stop_reason(M, np.zeros(3), np.array([0, np.nan]), np.zeros(2),
                                      np.zeros(2), 1.0)
    assert "velocity of joint 'a'" in stop_reason(M, np.zeros(3), np.zeros(2),
                                                  np.array([np.inf, 0]), np.zeros(2), 1.0)
    assert "element 1 of 3" in stop_reason(M, np.array([0, np.nan, 0]), np.zeros(2),
                                           np.zeros(2), np.zeros(2), 1.0)
    assert "joint 'b': tracking error 2 rad exceeded divergence_error = 1 rad" == stop_reason(
        M, np.zeros(3), np.array([0.0, 2.0]), np.zeros(2), np.zeros(2), 1.0)
    M.joint_types = ["revolute", "prismatic"]   # a prismatic joint's error is in m
    assert "joint 'b': tracking error 2 m exceeded divergence_error = 1 m" == stop_reason(
        M, np.zeros(3), np.array([0.0, 2.0]), np.zeros(2), np.zeros(2), 1.0)
    assert "factorisation failed" in failed_step_reason(np.linalg.LinAlgError("not PD"))


# --- the escaping and the term bound, on random input ----------------------------------------
def test_comment_text_is_inert_for_random_hostile_strings():
    import random

    alphabet = list("*/\\?#$()\"'\n\r\t\x00\x0b\x0c\x1b ab") + ["\u202e", "\u2028", "\u2029",
                                                              "\u200b", "\ufeff", "é", "\x85"]
    rng = random.Random(5)
    for _ in range(3000):
        text = "".join(rng.choice(alphabet) for _ in range(rng.randint(0, 30)))
        out = untrusted.comment_text(text)
        assert out.isprintable() or out == ""
        for bad in ("*/", "/*", "??", "\\", "\n", "\r", "\u2028", "\u202e"):
            assert bad not in out, (text, out)
    assert untrusted.file_label("a\n$(x)*/.toml") == "a___x___.toml"


def test_expanded_terms_bounds_sympy_expand():
    import random

    import sympy as sp

    from modelgen.specs.common import expanded_terms

    q1, q2, t = sp.symbols("q1 q2 t", real=True)
    atoms = [q1, q2, t, sp.cos(q1), sp.sin(q2), sp.Integer(2)]
    rng = random.Random(7)

    def rand(depth):
        if depth == 0 or rng.random() < 0.3:
            return rng.choice(atoms)
        kind = rng.choice(["add", "mul", "pow"])
        if kind == "add":
            return sp.Add(*(rand(depth - 1) for _ in range(rng.randint(2, 3))))
        if kind == "mul":
            return sp.Mul(*(rand(depth - 1) for _ in range(2)))
        return sp.Pow(rand(depth - 1), rng.randint(2, 4))

    for _ in range(200):
        e = rand(3)
        assert len(sp.Add.make_args(sp.expand(e))) <= expanded_terms(e), e

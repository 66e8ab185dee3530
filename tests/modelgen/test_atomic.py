"""Atomic publish of `modelgen build` output: SIGKILLs at random points and concurrent builds of
one spec never leave `out/<name>` absent, partial or mixed, and leftovers are cleaned up.

Builds run in forked children (the imports are warm, so a planar2 build takes ~0.1 s and the
kills land all over it); two specs with the same name and different content alternate, so a
reader can tell a complete folder of either from a mixture.
"""
import os
import random
import signal
import time
from pathlib import Path

import pytest

from modelgen.cli import main as modelgen_main
from modelgen.emit import render
from modelgen.specs import load_spec

ROBOTS = Path(__file__).resolve().parents[2] / "robots"


@pytest.fixture
def two_specs(tmp_path):
    a = tmp_path / "a" / "planar2.toml"
    b = tmp_path / "b" / "planar2.toml"
    for path, true in ((a, "2.0"), (b, "2.5")):
        path.parent.mkdir()
        path.write_text((ROBOTS / "planar2.toml").read_text().replace(
            "true = 2.0", f"true = {true}"))
    expected = [render(load_spec(p)) for p in (a, b)]
    assert expected[0]["model.json"] != expected[1]["model.json"]
    return (a, b), expected


def fork_build(out, spec, repeat=1):
    pid = os.fork()
    if pid == 0:   # child: never return into pytest
        code = 0
        try:
            with open(os.devnull, "w") as null:
                os.dup2(null.fileno(), 1)
                os.dup2(null.fileno(), 2)
            for _ in range(repeat):
                code = code or modelgen_main(["build", "--out", str(out), str(spec)])
        except BaseException:
            code = 1
        os._exit(code)
    return pid


def complete(target: Path, expected) -> bool:
    """target holds exactly one of the expected file sets, byte for byte."""
    names = sorted(os.listdir(target))
    contents = {n: (target / n).read_text(encoding="utf-8") for n in names}
    return any(contents == files for files in expected)


def leftovers(out: Path):
    return [p.name for p in out.iterdir() if p.name.startswith(".")]


def run_kills(tmp_path, two_specs, kills):
    (a, b), expected = two_specs
    out = tmp_path / "out"
    assert modelgen_main(["build", "--out", str(out), str(a)]) == 0
    target = out / "planar2"
    durations = []   # the fastest of three warm builds: later builds are no slower, so kills
    for spec in (b, a, b):   # timed against it land inside a running build
        t0 = time.perf_counter()
        pid = fork_build(out, spec)
        assert os.waitpid(pid, 0)[1] == 0
        durations.append(time.perf_counter() - t0)
    duration = min(durations)
    rng = random.Random(12)
    interrupted = 0   # kills that left a temporary behind: they hit the writing phase
    alive = 0         # kills that found the build still running
    for k in range(kills):
        pid = fork_build(out, (a, b)[k % 2])
        # half anywhere in the build, half near its end, where the files are written
        span = (0.0, 1.0) if k % 4 < 2 else (0.75, 1.0)
        time.sleep(rng.uniform(*span) * duration)
        if os.waitpid(pid, os.WNOHANG) == (0, 0):   # still running: kill it mid-build
            alive += 1
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        assert target.is_dir(), f"kill {k}: target missing"
        assert complete(target, expected), f"kill {k}: partial or mixed target"
        interrupted += bool(leftovers(out))
    assert modelgen_main(["build", "--out", str(out), str(a)]) == 0
    assert leftovers(out) == []                 # killed writers' temporaries are gone
    assert complete(target, expected[:1])
    return alive, interrupted


def test_kills_never_leave_target_absent_or_partial(tmp_path, two_specs, capsys):
    run_kills(tmp_path, two_specs, kills=20)


@pytest.mark.slow
def test_200_kills(tmp_path, two_specs, capsys):
    """Most kills land in a running build; how many hit the short writing phase depends on the
    machine's timing (0 happened under load), so that count is reported, not required."""
    alive, interrupted = run_kills(tmp_path, two_specs, kills=200)
    assert alive > 100
    print(f"{alive} of 200 kills hit a running build, {interrupted} its writing phase")


def run_concurrent(tmp_path, two_specs, builds):
    (a, b), expected = two_specs
    out = tmp_path / "out"
    assert modelgen_main(["build", "--out", str(out), str(a)]) == 0
    target = out / "planar2"
    pids = [fork_build(out, a, repeat=builds), fork_build(out, b, repeat=builds)]
    polls, missing, partial, replaced = 0, 0, 0, 0
    running = set(pids)
    codes = []
    deadline = time.monotonic() + 60 + 2 * builds
    while running:
        if time.monotonic() > deadline:   # a hung child (fork in a threaded process)
            for pid in running:
                os.kill(pid, signal.SIGKILL)
            pytest.fail(f"builds did not finish in time: {running}")
        polls += 1
        try:
            fd = os.open(target, os.O_RDONLY | os.O_DIRECTORY)
        except FileNotFoundError:
            missing += 1
            continue
        try:   # one folder, read through its descriptor (a reader that lists, then opens)
            contents = {}
            for name in os.listdir(fd):
                with open(os.open(name, os.O_RDONLY, dir_fd=fd), encoding="utf-8") as fh:
                    contents[name] = fh.read()
            intact = os.fstat(fd).st_ino == os.stat(target).st_ino
        except FileNotFoundError:   # it was replaced and its old copy removed while reading
            intact = False
        finally:
            os.close(fd)
        if not intact:
            replaced += 1
        elif not any(contents == files for files in expected):
            partial += 1
        for pid in list(running):
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                running.discard(pid)
                codes.append(status)
    assert codes == [0, 0], codes              # no build failed
    assert missing == 0 and partial == 0, (missing, partial, replaced, polls)
    assert polls > builds                      # the reader really raced the writers
    assert leftovers(out) == []


@pytest.mark.slow   # two full builds racing
def test_concurrent_builds_of_one_spec(tmp_path, two_specs, capsys):
    run_concurrent(tmp_path, two_specs, builds=20)


@pytest.mark.slow
def test_2x300_concurrent_builds(tmp_path, two_specs, capsys):
    run_concurrent(tmp_path, two_specs, builds=300)


def test_two_writers_never_delete_each_others_temporaries(tmp_path):
    """A leftover is only removed when no live writer holds its lock."""
    import fcntl

    from modelgen.atomic import atomic_dir

    out = tmp_path / "out"
    out.mkdir()
    live = out / ".x.tmp-live"
    live.mkdir()
    fd = os.open(live, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX)
    dead = out / ".x.tmp-dead"
    dead.mkdir()
    (dead / "half").write_text("partial")
    try:
        atomic_dir(out / "x", lambda tmp: (tmp / "f").write_text("1"))
        assert live.is_dir() and not dead.exists()
        assert (out / "x" / "f").read_text() == "1"
    finally:
        os.close(fd)


def test_fallback_without_exchange_restores_a_target_left_aside(tmp_path, monkeypatch):
    """Where renameat2 is unavailable the old folder is renamed aside first; if the writer dies
    before the new one is in place, the next run puts the old one back before anything else."""
    from modelgen import atomic

    monkeypatch.setattr(atomic, "exchange", lambda a, b: False)
    out = tmp_path / "out"
    atomic.atomic_dir(out / "x", lambda tmp: (tmp / "f").write_text("old"))
    os.rename(out / "x", out / ".x.old-killed")        # what a kill mid-publish leaves
    seen = []

    def fill(tmp):
        seen.append((out / "x" / "f").read_text())    # restored before the new one is built
        (tmp / "f").write_text("new")

    atomic.atomic_dir(out / "x", fill, owned=lambda folder: True)
    assert seen == ["old"]
    assert (out / "x" / "f").read_text() == "new" and leftovers(out) == []


def test_leftovers_of_the_earlier_publisher_are_removed(tmp_path):
    """The previous version left `.<name>.<random>` and `.<name>.old.<random>/<name>` behind."""
    from modelgen.atomic import atomic_dir

    out = tmp_path / "out"
    (out / ".x.old.ab12cd_9" / "x").mkdir(parents=True)
    (out / ".x.k2j3h4g5").mkdir()
    (out / ".xy.k2j3h4g5").mkdir()          # another name's: kept
    atomic_dir(out / "x", lambda tmp: (tmp / "f").write_text("1"))
    assert sorted(p.name for p in out.iterdir()) == [".xy.k2j3h4g5", "x"]

"""Limits and helpers for input from outside (specs, URDFs, experiment files).

Spec files and URDFs travel between labs, so every byte of them is untrusted: files are read
only if they are regular and small, names follow a strict grammar (`check_c_name`), free text
is escaped for the comment it lands in (`comment_text`, `file_label`), numbers must fit the
float build of the generated code (`check_real`), expressions have a size budget and the whole
derivation a time budget (`deadline`). README section "Untrusted input" states the numbers.
"""
from __future__ import annotations

import errno
import math
import os
import re
import signal
import stat
import threading
import unicodedata
from contextlib import contextmanager

MAX_SPEC_BYTES = 1 << 20          # 1 MiB: the bundled specs are < 3 kB
MAX_URDF_BYTES = 16 << 20         # 16 MiB: vendor URDFs are < 1 MB (meshes are not read)
MAX_DESCRIPTION = 4096            # characters of a spec's description
MAX_NAME = 64                     # characters of a joint, parameter or constant name
MAX_ROBOT_NAME = 40               # characters of a spec's `name` (prefix of every C symbol)
MAX_JOINTS = 64
MAX_EXPRESSION_CHARS = 4096       # one expression string
MAX_EXPRESSION_NODES = 2000       # nodes of its parse tree
MAX_EXPRESSION_DEPTH = 64         # nesting of its parse tree
MAX_EXPANDED_TERMS = 20000        # terms once multiplied out (upper bound, see expanded_terms)
DERIVATION_SECONDS = 1800.0       # default --budget of modelgen build/check per spec

# The generated code compiles as double and as float (-D<NAME>_REAL_FLOAT): every literal must
# be a normal float (or zero).
FLT_MAX = 3.4028234663852886e38
FLT_MIN = 1.1754943508222875e-38

C_KEYWORDS = frozenset("""
auto break case char const continue default do double else enum extern float for goto if
inline int long register restrict return short signed sizeof static struct switch typedef
union unsigned void volatile while _Alignas _Alignof _Atomic _Bool _Complex _Generic
_Imaginary _Noreturn _Static_assert _Thread_local bool true false NULL
""".split())


def real_range_problem(value: float) -> str | None:
    """Why `value` cannot be a literal of the float build, or None."""
    try:
        value = float(value)
    except OverflowError:   # a huge integer
        return "the number exceeds the largest float"
    if math.isinf(value):
        return f"the number exceeds the largest float ({FLT_MAX:.4g})"
    if math.isnan(value):
        return "the number is not finite"
    if value != 0.0 and abs(value) < FLT_MIN:
        return (f"{value!r} is below the smallest normal float ({FLT_MIN:.4g}); the float "
                "build would flush it to zero (write 0 if that is meant)")
    if abs(value) > FLT_MAX:
        return f"{value!r} exceeds the largest float ({FLT_MAX:.4g})"
    return None


def check_real(error, path, key, value) -> float:
    problem = real_range_problem(value)
    if problem:
        raise error(path, key, f"{problem}: numbers must be 0 or within "
                    f"{FLT_MIN:.4g}..{FLT_MAX:.4g} in magnitude (the generated code also "
                    "compiles with float)")
    return float(value)


def check_c_name(error, path, key, value, limit=MAX_NAME):
    """Names that become C identifiers or comment text: bounded, not a C keyword."""
    if len(value) > limit:
        raise error(path, key, f"name {value[:20]!r}... is {len(value)} characters long "
                    f"(at most {limit})")
    if value in C_KEYWORDS:
        raise error(path, key, f"{value!r} is a C keyword")


def comment_text(text: str) -> str:
    """`text` as one line that is inert inside a C block comment and a #-comment of make or
    CMake: control, format (bidi) and separator characters become spaces (no newline can end
    the comment), `*/` and `/*` are broken up, backslashes (line splicing, also after the
    `??/` trigraph) become `/`, and `??` is split so that no trigraph forms."""
    out = "".join(ch if ch == " " or unicodedata.category(ch)[0] not in "CZ" else " "
                  for ch in text)
    out = out.replace("\\", "/")
    while "*/" in out or "/*" in out:
        out = out.replace("*/", "* /").replace("/*", "/ *")
    while "??" in out:
        out = out.replace("??", "? ?")
    return out


_FILE_CHARS = re.compile(r"[^A-Za-z0-9._+-]")


def file_label(name: str, limit=80) -> str:
    """A file name as it may appear in generated comments: [A-Za-z0-9._+-] only."""
    label = _FILE_CHARS.sub("_", name)
    return label if len(label) <= limit else label[:limit - 3] + "..."


def read_limited(error, path, key, limit: int, what="file") -> bytes:
    """The bytes of a regular file of at most `limit` bytes. Never blocks on a FIFO or a
    device (opened non-blocking, then checked with fstat) and reports symlink loops, folders
    and oversized files through `error(path, key, message)`."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | os.O_NOCTTY)
    except OSError as exc:
        reasons = {errno.ENOENT: "not found", errno.ELOOP: "is a symbolic link loop",
                   errno.EACCES: "permission denied", errno.ENOTDIR: "not found (a path "
                   "component is not a folder)", errno.ENAMETOOLONG: "name too long"}
        raise error(path, key, f"{what} {reasons.get(exc.errno, exc.strerror)}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = ("a folder" if stat.S_ISDIR(st.st_mode) else
                    "a FIFO" if stat.S_ISFIFO(st.st_mode) else
                    "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else
                    "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
            raise error(path, key, f"{what} is {kind}, expected a regular file")
        if st.st_size > limit:
            raise error(path, key, f"{what} has {st.st_size} bytes (at most {limit})")
        chunks, total = [], 0
        while True:   # the size may change while reading: stop one byte past the limit
            chunk = os.read(fd, min(1 << 20, limit + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > limit:
                raise error(path, key, f"{what} has more than {limit} bytes")
        return b"".join(chunks)
    except OSError as exc:
        raise error(path, key, f"cannot read {what}: {exc.strerror}") from None
    finally:
        os.close(fd)


def parse_toml(error, path, data: bytes) -> dict:
    """TOML from bytes; deeply nested arrays (RecursionError) are bad input too."""
    import tomllib

    try:
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise error(path, None, "not a UTF-8 text file") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(path, None, f"not valid TOML: {exc}") from None
    except RecursionError:
        raise error(path, None, "not valid TOML: nested too deeply") from None


class BudgetExceeded(Exception):
    """Raised inside the guarded code when its time budget is used up."""


@contextmanager
def deadline(seconds):
    """Raise BudgetExceeded in the guarded block after `seconds` of wall time (SIGALRM; main
    thread only, elsewhere the block runs unguarded). None or <= 0: no limit."""
    if not seconds or seconds <= 0 or threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_alarm(signum, frame):
        raise BudgetExceeded()

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)

"""C code generation and an on-disk cache of compiled CasADi functions.

A compiled library is keyed by the SHA-256 of its generated C source, the compiler command and
the CasADi version, so any change of the model, the cost or the flags compiles anew, and an
unchanged one loads in milliseconds. Crane parameters are function inputs, never constants, so
one library serves every crane. The cache lives in ``$KBPLAN_CACHE`` (default
``~/.cache/kbplan``); libraries are written to a temporary name and renamed, so a crash or a
parallel run never leaves a broken library under the final name.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Hashable, Iterator
from pathlib import Path
from typing import TypeVar

import casadi as ca

T = TypeVar("T")

#: -O1: higher levels make the generated code no faster and gcc much slower, and casadi.cse
#: before code generation only repeats -O1's own elimination (the figures: docs/compile.md);
#: -march=x86-64 keeps FMA contraction out, so the numbers do not depend on the machine
CFLAGS = ("-O1", "-fPIC", "-shared", "-march=x86-64", "-fno-math-errno")
_loaded: dict[str, tuple[dict[str, ca.Function], Path]] = {}
#: everything this process builds once (compiled libraries, symbolic graphs, horizon
#: wrappers, mapped functions), by (kind, key): see :func:`remembered`
_memo: dict[tuple[str, Hashable], object] = {}
#: compile and load counts; memo_hits / memo_misses count the compiled kind (code generated)
stats: dict[str, float] = {"compile_s": 0.0, "codegen_s": 0.0, "compiled": 0, "loaded": 0,
                           "memo_hits": 0, "memo_misses": 0, "index_hits": 0}


def cache_dir() -> Path:
    d = Path(os.environ.get("KBPLAN_CACHE", Path.home() / ".cache" / "kbplan"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def compiler() -> str | None:
    if os.environ.get("KBPLAN_NO_COMPILE"):
        return None
    return shutil.which(os.environ.get("CC", "gcc"))


def compile_functions(tag: str, functions: list[ca.Function]) -> dict[str, ca.Function]:
    """Compiled versions of ``functions`` (same names and signatures), from cache when possible.

    Without a C compiler (or with ``KBPLAN_NO_COMPILE=1``) the functions are returned as they
    are, evaluated by CasADi's virtual machine: slower, same numbers.
    """
    return _compile(tag, functions)[0]


def _compile(tag: str, functions: list[ca.Function]) -> tuple[dict[str, ca.Function],
                                                              Path | None]:
    """:func:`compile_functions`, and the library the functions were loaded from (None when
    they run in the virtual machine)."""
    cc = compiler()
    if cc is None:
        return {f.name(): f for f in functions}, None
    t0 = time.perf_counter()
    gen = ca.CodeGenerator(f"{tag}.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    source = gen.dump()
    key = hashlib.sha256(
        "\n".join([source, cc, *CFLAGS, ca.__version__]).encode()
    ).hexdigest()[:20]
    stats["codegen_s"] += time.perf_counter() - t0
    if key in _loaded:
        return _loaded[key]
    name = f"{tag}_{key}"
    command = lambda src, out: [cc, *CFLAGS, src, "-o", out, "-lm"]  # noqa: E731
    if in_background(name, source, f"{tag}.c", command):
        return {f.name(): f for f in functions}, None  # the virtual machine until gcc is done
    try:
        lib = cached_library(name, source, f"{tag}.c", command)
    except CompileError as err:
        raise RuntimeError(f"gcc failed on generated code:\n{str(err)[-2000:]}") from None
    compiled = {f.name(): ca.external(f.name(), str(lib)) for f in functions}
    _loaded[key] = compiled, lib
    return compiled, lib


#: a library expected to take longer than this to compile, s, is compiled in the background
#: when background compiles are on (:func:`background`): the run evaluates its functions in
#: CasADi's virtual machine meanwhile (slower, the same numbers) and later runs load it
BACKGROUND_S = 4.0
#: background compiles: None follows ``$KBPLAN_COMPILE`` (``background`` on, else off);
#: :func:`background` sets it for a block
_background: list[bool] = []


def background_compiles() -> bool:
    """Whether a long compile goes to the background now (see BACKGROUND_S)."""
    if _background:
        return _background[-1]
    return os.environ.get("KBPLAN_COMPILE", "") == "background"


@contextlib.contextmanager
def background(on: bool = True) -> Iterator[None]:
    """Within the block, long compiles go to the background (``on``) or are waited for;
    ``$KBPLAN_COMPILE`` (``background`` | ``wait``) overrides both."""
    env = os.environ.get("KBPLAN_COMPILE", "")
    _background.append(env == "background" if env in ("background", "wait") else on)
    try:
        yield
    finally:
        _background.pop()


#: a background compile's lock older than this, s, is stale (the machine restarted and
#: another process took its pid)
LOCK_STALE_S = 3600.0


def _building(lock: Path) -> bool:
    """A background compile holds ``lock`` (its process is alive)."""
    try:
        if time.time() - lock.stat().st_mtime > LOCK_STALE_S:
            return False
        pid = int(lock.read_text().strip() or 0)
        os.kill(pid, 0)
    except (OSError, ValueError):
        return False
    return True


def in_background(name: str, source: str, source_name: str,
                  command: Callable[[str, str], list[str]],
                  expected: float | None = None) -> bool:
    """True when library ``name`` (see :func:`cached_library`) is missing and is being
    compiled by a process of its own (started here, or by another run already): a long
    compile (``expected`` seconds, default from the source's size) with background compiles
    on. The compiler writes to a temporary name, renamed into place when it is done."""
    lib = cache_dir() / f"{name}.so"
    if lib.exists() or not background_compiles():
        return False
    if expected is None:
        expected = expected_seconds(name, len(source.encode()))
    lock = cache_dir() / f"{name}.building"
    if _building(lock):
        _report({"event": "background", "what": describe(name), "expected_s": expected,
                 "elapsed_s": 0.0, "already": True})
        return True
    if expected < BACKGROUND_S:
        return False
    import shlex

    tmp = Path(tempfile.mkdtemp(dir=cache_dir()))
    src = tmp / source_name
    src.write_text(source)
    out = tmp / "lib.so"
    q = shlex.quote
    script = (f"{' '.join(map(q, command(str(src), str(out))))} && mv -f {q(str(out))} "
              f"{q(str(lib))}; rm -rf {q(str(tmp))} {q(str(lock))}")
    proc = subprocess.Popen(["sh", "-c", script], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # it outlives this run, and its Ctrl-C
    lock.write_text(str(proc.pid))
    stats["background"] = stats.get("background", 0) + 1
    _report({"event": "background", "what": describe(name), "expected_s": expected,
             "elapsed_s": 0.0, "already": False})
    return True


class CompileError(RuntimeError):
    """The compiler refused a source; the message is its stderr."""


#: what each library is, for the line printed before it compiles (by its name's prefix)
WHAT = (("kbplan_dyn", "the crane's dynamics"), ("kbplan_cost", "the cost and constraints"),
        ("kbplan_obst", "an obstacle kind's constraint rows"),
        ("kbplan_roll", "the rollout"), ("kbplan_ddp_backward", "the DDP backward step"),
        ("kbplan_plant", "the plant model for execution"),
        ("coal_batch", "the collision checker"))
#: gcc's speed on generated code at CFLAGS, seconds per MB of source, before the cache has
#: timed a compile of the same kind (then that one's rate is used)
DEFAULT_S_PER_MB = 25.0
#: the compiler's start-up, s: a small source's time says nothing of the rate
STARTUP_S = 0.5
#: seconds between progress reports while the compiler runs
TICK_S = 1.0
#: who is told about compiles: each gets dicts with ``event`` start | tick | done (or
#: background: the compile runs on in a process of its own), ``what``,
#: ``expected_s`` and ``elapsed_s``; :func:`reporting` installs one for a block
_reporters: list[Callable[[dict], None]] = []


def describe(name: str) -> str:
    """The words for a library named ``name`` (its tag and key)."""
    import re

    m = re.match(r"kbplan_obst_(sphere|box|cylinder|halfspace)(v|p\d+)?_", name)
    if m:  # kbplan.ocp.obstacle_code.compiled_obstacle: the shape, then the motion
        shape = {"halfspace": "half-space"}.get(m.group(1), m.group(1))
        motion = m.group(2) or ""
        how = (" moving at a constant velocity" if motion == "v" else
               f" on a path of {motion[1:]} waypoints" if motion else "")
        return f"the constraint rows of a {shape} obstacle{how}"
    return next((w for p, w in WHAT if name.startswith(p)), name)


def _times_file() -> Path:
    return cache_dir() / "compile_times.json"


def expected_seconds(name: str, size: int) -> float:
    """The expected compile time of a source of ``size`` bytes: the rate of the last compile
    of the same kind in this cache, else DEFAULT_S_PER_MB."""
    try:
        rate = float(json.loads(_times_file().read_text())[describe(name)])
    except (OSError, ValueError, KeyError, TypeError):
        rate = DEFAULT_S_PER_MB
    return STARTUP_S + rate * size / 1e6


def _record_time(name: str, size: int, seconds: float) -> None:
    if size < 100_000:
        return
    path = _times_file()
    try:
        data = json.loads(path.read_text())
        if not isinstance(data, dict):
            data = {}
    except (OSError, ValueError):
        data = {}
    data[describe(name)] = max(seconds - STARTUP_S, 0.0) / size * 1e6
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    with contextlib.suppress(OSError):
        tmp.write_text(json.dumps(data, indent=1, sort_keys=True))
        os.replace(tmp, path)


def _stderr_reporter(event: dict) -> None:
    """The default: a line on stderr before a compile and one after it; on a terminal the
    line counts the seconds while the compiler runs."""
    tty = sys.stderr.isatty()
    head = f"kbplan: compiling {event['what']} (one-time, about {event['expected_s']:.0f} s)"
    if event["event"] == "start":
        print(head + " ...", file=sys.stderr, end="" if tty else "\n", flush=True)
    elif event["event"] == "tick" and tty:
        print(f"\r{head} ... {event['elapsed_s']:.0f} s", file=sys.stderr, end="", flush=True)
    elif event["event"] == "background":
        state = "still compiling" if event.get("already") else "compiling"
        print(f"kbplan: {state} {event['what']} in the background (one-time, about "
              f"{event['expected_s']:.0f} s); until then it runs uncompiled (slower, the "
              "same numbers)", file=sys.stderr, flush=True)
    elif event["event"] == "done":
        line = f"kbplan: compiled {event['what']} in {event['elapsed_s']:.0f} s"
        print(f"\r{line}\033[K" if tty else line, file=sys.stderr, flush=True)


@contextlib.contextmanager
def reporting(reporter: Callable[[dict], None]) -> Iterator[None]:
    """Within the block, compiles are told to ``reporter`` instead of printed on stderr."""
    _reporters.append(reporter)
    try:
        yield
    finally:
        _reporters.remove(reporter)


def _report(event: dict) -> None:
    (_reporters[-1] if _reporters else _stderr_reporter)(event)


def _run_compiler(cmd: list[str], what: str, expected: float) -> subprocess.CompletedProcess:
    """``cmd`` run to its end, reporting start, a tick every TICK_S and done."""
    t0 = time.perf_counter()
    event = {"what": what, "expected_s": expected}
    _report({**event, "event": "start", "elapsed_s": 0.0})
    with tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, text=True)
        try:
            while True:
                try:
                    proc.wait(timeout=TICK_S)
                    break
                except subprocess.TimeoutExpired:
                    _report({**event, "event": "tick", "elapsed_s": time.perf_counter() - t0})
        except BaseException:  # Ctrl-C: no compiler left running
            proc.kill()
            proc.wait()
            raise
        err.seek(0)
        stderr = err.read()
    _report({**event, "event": "done", "elapsed_s": time.perf_counter() - t0})
    return subprocess.CompletedProcess(cmd, proc.returncode, "", stderr)


def cached_library(name: str, source: str, source_name: str,
                   command: Callable[[str, str], list[str]]) -> Path:
    """The shared library ``<cache>/<name>.so`` (``name`` carries the key of everything it is
    built from), compiled from ``source`` when missing: written as ``source_name`` in a
    temporary folder of the cache, compiled by ``command(source_path, output_path)``, and
    renamed into place, so a crash or a parallel build never leaves a broken library.
    The compile is reported before it starts (what, the expected time) and while it runs
    (see :func:`reporting`). Raises CompileError when the compiler fails."""
    lib = cache_dir() / f"{name}.so"
    if lib.exists():
        stats["loaded"] += 1
        return lib
    with _compiling(cache_dir() / f"{name}.lock"):
        if lib.exists():  # another process compiled it while this one waited
            stats["loaded"] += 1
            return lib
        return _compile_library(lib, name, source, source_name, command)


@contextlib.contextmanager
def _compiling(lock: Path) -> Iterator[None]:
    """Holds an exclusive lock on ``lock`` (a file of the cache) for the block: two processes
    that need the same library (parallel test workers, sweep workers) compile it once, the
    second waits and loads it. Where file locks do not exist the block runs unlocked (the
    rename still keeps a parallel build from leaving a broken library)."""
    try:
        import fcntl
    except ImportError:  # not POSIX
        yield
        return
    with open(lock, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _compile_library(lib: Path, name: str, source: str, source_name: str,
                     command: Callable[[str, str], list[str]]) -> Path:
    t0 = time.perf_counter()
    size = len(source.encode())
    with tempfile.TemporaryDirectory(dir=cache_dir()) as tmp:
        src = Path(tmp) / source_name
        src.write_text(source)
        out = Path(tmp) / "lib.so"
        proc = _run_compiler(command(str(src), str(out)), describe(name),
                             expected_seconds(name, size))
        if proc.returncode != 0:
            raise CompileError(proc.stderr)
        os.replace(out, lib)
    took = time.perf_counter() - t0
    _record_time(name, size, took)
    stats["compile_s"] += took
    stats["compiled"] += 1
    return lib


def remembered(kind: str, key: Hashable, build: Callable[[], T]) -> T:
    """``build()``, once per (kind, key) in this process: the one memo of everything kbplan
    builds once and shares (compiled libraries, a problem structure's symbolic functions,
    DDP's horizon wrappers, mapped functions). ``key`` must name everything the built object
    depends on."""
    full = (kind, key)
    try:
        hit = _memo[full]
    except KeyError:
        if kind == "compiled":
            stats["memo_misses"] += 1
        hit = _memo[full] = build()
    else:
        if kind == "compiled":
            stats["memo_hits"] += 1
    return hit  # type: ignore[return-value]


def forget() -> None:
    """Forget everything remembered in this process, loaded libraries included (the on-disk
    cache stays): the next build starts from nothing, as a fresh process would."""
    _memo.clear()
    _loaded.clear()


def compiled_once(tag: str, key: Hashable,
                  build: Callable[[], list[ca.Function]]) -> dict[str, ca.Function]:
    """``compile_functions(tag, build())``, remembered in this process under ``key``: a second
    problem of the same structure gets the same compiled functions without building its
    graphs or generating code (which takes longer than finding the library in the cache).

    ``key`` must name everything the generated code depends on (every number baked into the
    graphs included); the compiler, its flags and the cache folder are added here, so a test
    that switches them gets its own entry.
    """
    full = (tag, key, compiler(), CFLAGS, str(cache_dir()))
    return remembered("compiled", full, lambda: _indexed(tag, key, build))


def code_fingerprint() -> str:
    """A digest of kbplan's own source (every ``.py`` file of the package): a key that holds
    for the code that built it and no other."""
    if "code" not in _fingerprint:
        root = Path(__file__).resolve().parent
        h = hashlib.sha256()
        for path in sorted(root.rglob("*.py")):
            h.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
        _fingerprint["code"] = h.hexdigest()[:20]
    return _fingerprint["code"]


_fingerprint: dict[str, str] = {}


def _index_entry(tag: str, key: Hashable, cc: str) -> Path:
    """Where :func:`compiled_once` records the library of ``(tag, key)``: keyed by the tag,
    the key's repr, the compiler and its flags, CasADi's version and kbplan's code."""
    digest = hashlib.sha256(repr((tag, key, cc, CFLAGS, ca.__version__,
                                  code_fingerprint())).encode()).hexdigest()[:20]
    return cache_dir() / "index" / f"{tag}_{digest}.json"


def _indexed(tag: str, key: Hashable, build: Callable[[], list[ca.Function]]
             ) -> dict[str, ca.Function]:
    """``compile_functions(tag, build())`` through the cache's index: a process that meets a
    structure an earlier process of the same code compiled loads its library by the index
    entry, without building the graphs or generating the code (on a new task most of the
    first solve's set-up: a second or two). A missing, unreadable or stale entry builds as
    before and writes the entry anew."""
    cc = compiler()
    if cc is None:
        return compile_functions(tag, build())
    entry = _index_entry(tag, key, cc)
    try:
        known = json.loads(entry.read_text())
        lib = cache_dir() / known["library"]
        names = [str(n) for n in known["functions"]]
        if lib.exists() and names:
            out = {n: ca.external(n, str(lib)) for n in names}
            stats["loaded"] += 1
            stats["index_hits"] += 1
            return out
    except (OSError, ValueError, KeyError, TypeError, RuntimeError):
        pass
    out, lib = _compile(tag, build())
    if lib is not None and lib.parent == cache_dir():
        entry.parent.mkdir(exist_ok=True)
        tmp = entry.with_suffix(f".{os.getpid()}.tmp")
        with contextlib.suppress(OSError):
            tmp.write_text(json.dumps({"library": lib.name, "functions": list(out)}))
            os.replace(tmp, entry)
    return out


def _derive(kind: str, f: ca.Function, n: int) -> ca.Function:
    # each entry holds f, so its id cannot be reused by another function while it lives
    pair = remembered(kind, (id(f), n),
                      lambda: (f, f.map(n) if kind == "map" else f.mapaccum(n)))
    return pair[1]


def mapped(f: ca.Function, n: int) -> ca.Function:
    """``f.map(n)``, built once per function and n in this process (building one costs more
    than a call)."""
    return _derive("map", f, n)


def accumulated(f: ca.Function, n: int) -> ca.Function:
    """``f.mapaccum(n)`` (f chained n times), built once per function and n in this process."""
    return _derive("mapaccum", f, n)

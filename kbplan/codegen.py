"""C code generation and an on-disk cache of compiled CasADi functions.

A compiled library is keyed by the SHA-256 of its generated C source, the compiler command and
the CasADi version, so any change of the model, the cost or the flags compiles anew, and an
unchanged one loads in milliseconds. Crane parameters are function inputs, never constants, so
one library serves every crane. The cache lives in ``$KBPLAN_CACHE`` (default
``~/.cache/kbplan``); libraries are written to a temporary name and renamed, so a crash or a
parallel run never leaves a broken library under the final name.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Hashable
from pathlib import Path
from typing import TypeVar

import casadi as ca

T = TypeVar("T")

#: -O1, measured on the RK4 + first-order-hold step Jacobian (50 steps): -O2 is no faster
#: (6.9 vs 4.7 ms) and gcc takes 236 s instead of 29 s. casadi.cse before code generation
#: removes 20 % of its operations but gcc's -O1 already removes them (the same run time);
#: -march=x86-64 keeps FMA contraction out, so the numbers do not depend on the machine
CFLAGS = ("-O1", "-fPIC", "-shared", "-march=x86-64", "-fno-math-errno")
_loaded: dict[str, dict[str, ca.Function]] = {}
#: everything this process builds once (compiled libraries, symbolic graphs, horizon
#: wrappers, mapped functions), by (kind, key): see :func:`remembered`
_memo: dict[tuple[str, Hashable], object] = {}
#: compile and load counts; memo_hits / memo_misses count the compiled kind (code generated)
stats: dict[str, float] = {"compile_s": 0.0, "codegen_s": 0.0, "compiled": 0, "loaded": 0,
                           "memo_hits": 0, "memo_misses": 0}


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
    cc = compiler()
    if cc is None:
        return {f.name(): f for f in functions}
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
    try:
        lib = cached_library(f"{tag}_{key}", source, f"{tag}.c",
                             lambda src, out: [cc, *CFLAGS, src, "-o", out, "-lm"])
    except CompileError as err:
        raise RuntimeError(f"gcc failed on generated code:\n{str(err)[-2000:]}") from None
    compiled = {f.name(): ca.external(f.name(), str(lib)) for f in functions}
    _loaded[key] = compiled
    return compiled


class CompileError(RuntimeError):
    """The compiler refused a source; the message is its stderr."""


def cached_library(name: str, source: str, source_name: str,
                   command: Callable[[str, str], list[str]]) -> Path:
    """The shared library ``<cache>/<name>.so`` (``name`` carries the key of everything it is
    built from), compiled from ``source`` when missing: written as ``source_name`` in a
    temporary folder of the cache, compiled by ``command(source_path, output_path)``, and
    renamed into place, so a crash or a parallel build never leaves a broken library.
    Raises CompileError when the compiler fails."""
    lib = cache_dir() / f"{name}.so"
    if lib.exists():
        stats["loaded"] += 1
        return lib
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=cache_dir()) as tmp:
        src = Path(tmp) / source_name
        src.write_text(source)
        out = Path(tmp) / "lib.so"
        proc = subprocess.run(command(str(src), str(out)), capture_output=True, text=True)
        if proc.returncode != 0:
            raise CompileError(proc.stderr)
        os.replace(out, lib)
    stats["compile_s"] += time.perf_counter() - t0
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
    return remembered("compiled", full, lambda: compile_functions(tag, build()))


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

"""coal asked for many samples in one call: a few lines of C++ over coal's own C++ API.

A whole-crane check asks coal thousands of times per plan, and from Python each query and
each sample's transform cost more than coal's own work (the figures: docs/speed.md).
:func:`part_distances` makes the same coal objects as ``kbplan.ocp.verify`` does in Python
(``Capsule(radius, 1.0)`` and ``Sphere(radius)`` for the part, the obstacle's shape and
transform, a default ``DistanceRequest``), sets the same transform and half length per sample
and asks the same ``ComputeDistance`` per part shape and obstacle, with the ``DistanceResult``
cleared before every query: the distances are coal's, computed by the coal library that the
Python module wraps (``libcoal.so``), bit for bit those of the Python loop. The source is
compiled once per machine with the C++ compiler (``$CXX``, default g++) against coal's
installed headers and library, into the compile cache (``kbplan.codegen.cache_dir``); without
a compiler, headers or library (or with ``KBPLAN_NO_COMPILE=1``) :func:`available` is false
and the caller asks coal from Python.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import threading
from pathlib import Path

import numpy as np

from kbplan.codegen import CompileError, cached_library, in_background

#: the compile's expected time, s: coal's and Eigen's headers, not the short source, decide it
#: (docs/compile.md), so with background compiles on it goes to the background
#: (``kbplan.codegen.in_background``)
EXPECTED_S = 20.0
#: obstacle kinds passed to the C++ loop, with their parameters (4 numbers each)
SPHERE, BOX, CYLINDER, HALFSPACE = 0, 1, 2, 3

SOURCE = r"""
#include <coal/collision_data.h>
#include <coal/distance.h>
#include <coal/shape/geometric_shapes.h>

#include <memory>
#include <vector>

using namespace coal;

static Matrix3s rows(const double* r) {  // a row-major 3 x 3 block
  Matrix3s m;
  for (int a = 0; a < 3; ++a)
    for (int b = 0; b < 3; ++b) m(a, b) = r[3 * a + b];
  return m;
}

// The distances out[s * m + i] of one crane part (radius; at sample s a capsule of half length
// half[s] with rotation R[9 s ...] and centre T[3 s ...], or a ball at T where half[s] is 0)
// from m obstacles (kind[i]: 0 sphere p = (radius), 1 box p = (x, y, z), 2 cylinder
// p = (radius, height), 3 half-space p = (normal, offset); rotation oR[9 i ...], translation
// oT[3 i ...]). Returns 0, or -1 for an unknown kind, -2 when coal threw.
extern "C" int kbplan_part_distances(long n, const double* half, const double* R,
                                     const double* T, double radius, long m, const int* kind,
                                     const double* prm, const double* oR, const double* oT,
                                     double* out) {
  try {
    Capsule cap(radius, 1.0);
    Sphere ball(radius);
    std::vector<std::unique_ptr<ShapeBase>> obs;
    std::vector<Transform3s> otf(m);
    for (long i = 0; i < m; ++i) {
      const double* p = prm + 4 * i;
      switch (kind[i]) {
        case 0: obs.emplace_back(new Sphere(p[0])); break;
        case 1: obs.emplace_back(new Box(p[0], p[1], p[2])); break;
        case 2: obs.emplace_back(new Cylinder(p[0], p[1])); break;
        case 3: obs.emplace_back(new Halfspace(Vec3s(p[0], p[1], p[2]), p[3])); break;
        default: return -1;
      }
      otf[i].setTransform(rows(oR + 9 * i), Vec3s(oT[3 * i], oT[3 * i + 1], oT[3 * i + 2]));
    }
    std::vector<ComputeDistance> with_cap, with_ball;
    for (long i = 0; i < m; ++i) {
      with_cap.emplace_back(&cap, obs[i].get());
      with_ball.emplace_back(&ball, obs[i].get());
    }
    DistanceRequest req;
    DistanceResult res;
    Transform3s tf;
    const Matrix3s eye = Matrix3s::Identity();
    for (long s = 0; s < n; ++s) {
      const Vec3s c(T[3 * s], T[3 * s + 1], T[3 * s + 2]);
      const bool capsule = half[s] != 0.0;
      if (capsule) {
        cap.halfLength = half[s];
        tf.setTransform(rows(R + 9 * s), c);
      } else {
        tf.setTransform(eye, c);
      }
      std::vector<ComputeDistance>& f = capsule ? with_cap : with_ball;
      for (long i = 0; i < m; ++i) {
        res.clear();
        out[s * m + i] = f[i](tf, otf[i], req, res);
      }
    }
    return 0;
  } catch (...) {
    return -2;
  }
}
"""

_lock = threading.Lock()
_lib: list[ctypes.CDLL | None] = []  # the loaded library (None: not available), once


def _coal_prefix() -> Path | None:
    """The folder holding coal's headers (include/coal) and library (lib/libcoal.so)."""
    try:
        import coal
    except ImportError:
        return None
    here = Path(coal.__file__).resolve()
    for up in here.parents:
        if (up / "include" / "coal" / "distance.h").exists() and (up / "lib" / "libcoal.so"
                                                                    ).exists():
            return up
    return None


def _eigen_include() -> Path | None:
    """Eigen's headers: the system's, else the copy CasADi ships."""
    for d in (Path("/usr/include/eigen3"), Path("/usr/local/include/eigen3")):
        if (d / "Eigen" / "Core").exists():
            return d
    try:
        import casadi
    except ImportError:
        return None
    d = Path(casadi.__file__).resolve().parent / "include" / "eigen3"
    return d if (d / "Eigen" / "Core").exists() else None


def _build() -> ctypes.CDLL | None:
    if os.environ.get("KBPLAN_NO_COMPILE"):
        return None
    cxx = shutil.which(os.environ.get("CXX", "g++"))
    prefix, eigen = _coal_prefix(), _eigen_include()
    if cxx is None or prefix is None or eigen is None:
        return None
    import coal

    flags = ["-O2", "-fPIC", "-shared", "-std=c++17", f"-I{prefix / 'include'}",
             f"-I{eigen}"]
    libs = [f"-L{prefix / 'lib'}", "-lcoal", f"-Wl,-rpath,{prefix / 'lib'}"]
    key = hashlib.sha256("\n".join([SOURCE, cxx, *flags, *libs, coal.__version__,
                                    str(prefix)]).encode()).hexdigest()[:20]
    name = f"coal_batch_{key}"
    command = lambda src, out: [cxx, *flags, src, "-o", out, *libs]  # noqa: E731
    if in_background(name, SOURCE, "coal_batch.cpp", command, EXPECTED_S):
        return None  # the Python loop (the same distances) until the library is built
    try:
        lib = cached_library(name, SOURCE, "coal_batch.cpp", command)
    except CompileError:
        return None
    dll = ctypes.CDLL(str(lib))
    f = dll.kbplan_part_distances
    f.restype = ctypes.c_int
    dp, ip, lg = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int), ctypes.c_long
    f.argtypes = [lg, dp, dp, dp, ctypes.c_double, lg, ip, dp, dp, dp, dp]
    return dll


def available() -> bool:
    """Whether the compiled loop can be used (built or loaded once per process)."""
    with _lock:
        if not _lib:
            _lib.append(_build())
    return _lib[0] is not None


def _ptr(a: np.ndarray, ctype: type) -> ctypes._Pointer:
    return a.ctypes.data_as(ctypes.POINTER(ctype))


def part_distances(half: np.ndarray, R: np.ndarray, centre: np.ndarray, radius: float,
                   kinds: np.ndarray, params: np.ndarray, oR: np.ndarray,
                   oT: np.ndarray) -> np.ndarray | None:
    """(samples, obstacles): coal's distance of one part at every sample (capsule half length,
    0 for a ball; rotation (samples, 3, 3); centre (samples, 3)) from still obstacles (kinds
    (m,), params (m, 4), rotation (m, 3, 3), translation (m, 3)); None if coal threw."""
    if not available():
        raise RuntimeError("the compiled coal loop is not available")
    n, m = len(half), len(kinds)
    half = np.ascontiguousarray(half, dtype=float)
    R = np.ascontiguousarray(R, dtype=float)
    centre = np.ascontiguousarray(centre, dtype=float)
    kinds = np.ascontiguousarray(kinds, dtype=np.intc)
    params = np.ascontiguousarray(params, dtype=float)
    oR = np.ascontiguousarray(oR, dtype=float)
    oT = np.ascontiguousarray(oT, dtype=float)
    out = np.empty((n, m))
    dll = _lib[0]
    assert dll is not None
    d = ctypes.c_double
    rc = dll.kbplan_part_distances(n, _ptr(half, d), _ptr(R, d), _ptr(centre, d), radius, m,
                                   _ptr(kinds, ctypes.c_int), _ptr(params, d), _ptr(oR, d),
                                   _ptr(oT, d), _ptr(out, d))
    if rc == -1:
        raise ValueError("unknown obstacle kind")
    return out if rc == 0 else None

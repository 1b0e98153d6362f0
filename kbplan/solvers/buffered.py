"""Zero-copy calls of CasADi Functions on numpy arrays."""

from __future__ import annotations

import casadi as ca
import numpy as np


class Buffered:
    """Calls a CasADi Function on numpy arrays through its zero-copy buffer interface.

    A dense r x c CasADi matrix is column-major, i.e. the memory of a C-contiguous numpy array
    of shape (c, r): inputs are passed, and outputs returned, in that transposed layout.
    Outputs are views of buffers reused on the next call.
    """

    def __init__(self, f: ca.Function) -> None:
        self.f = f
        self.buf, self._eval = f.buffer()
        self.out = [np.zeros((f.size2_out(i), f.size1_out(i))) for i in range(f.n_out())]
        for i, a in enumerate(self.out):
            assert f.sparsity_out(i).is_dense(), f"{f.name()}: output {i} must be dense"
            self.buf.set_res(i, memoryview(a))
        self._keep: list[np.ndarray] = [np.empty(0)] * f.n_in()

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        for i, a in enumerate(args):
            a = np.ascontiguousarray(a, dtype=float)
            if a.size != self.f.nnz_in(i):
                raise ValueError(f"{self.f.name()}: input {i} has {a.size} values, "
                                 f"needs {self.f.nnz_in(i)}")
            self._keep[i] = a
            self.buf.set_arg(i, memoryview(a))
        self._eval()
        return [o[0] if self.f.size2_out(i) == 1 else o for i, o in enumerate(self.out)]

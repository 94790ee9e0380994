"""The compiled sub-step (sim_plant/native/substep.cpp): the N-joint plant's tanh scheme on
Pinocchio's own C++ ABA, CRBA and sparse Cholesky, one call a sample instead of some sixteen
numpy and Pinocchio calls a sub-step (docs/robots.md, section 1, "The compiled sub-step").

It is optional. `make setup` builds it (tools/build_native.py) into the environment, under a
name that carries a digest of its source, Pinocchio's version and the compiler flags
(sim_plant/native_build.py), so a library built from other code is never loaded. Where it is absent, or NBC_NATIVE=0, or it
disagrees with the Python path on its first sample (`NativeTanh.create`), the plant integrates
in numpy with the same scheme and `unavailable()` says why.
"""
from __future__ import annotations

import ctypes
import functools
import importlib.metadata
import os

import numpy as np
import pinocchio as pin

from sim_plant.native_build import SWITCH_VARIABLE, library_path

CHECK_TOLERANCE = 1e-12           # relative disagreement with the Python path that refuses the library

_BUFFER_Q, _BUFFER_V, _BUFFER_TAU, _BUFFER_M = range(4)


@functools.cache
def _library() -> tuple[ctypes.CDLL | None, str]:
    """The loaded library with its signatures, or None and why not."""
    if os.environ.get(SWITCH_VARIABLE) == "0":
        return None, f"{SWITCH_VARIABLE}=0"
    try:
        path = library_path()
    except (OSError, importlib.metadata.PackageNotFoundError) as exc:
        return None, f"its source cannot be read ({exc})"
    if not path.is_file():
        return None, f"not built ({path} is missing: `make setup` or tools/build_native.py builds it)"
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as exc:
        return None, f"{path} does not load ({exc})"
    vp, dp = ctypes.c_void_p, ctypes.POINTER(ctypes.c_double)
    lib.nbc_create.restype = vp
    lib.nbc_create.argtypes = [ctypes.c_char_p, ctypes.c_long, dp, dp, ctypes.c_double,
                               ctypes.c_char_p, ctypes.c_long]
    lib.nbc_destroy.argtypes = [vp]
    lib.nbc_nq.argtypes = lib.nbc_nv.argtypes = [vp]
    lib.nbc_buffer.restype = dp
    lib.nbc_buffer.argtypes = [vp, ctypes.c_int]
    lib.nbc_mass.argtypes = [vp]
    lib.nbc_tanh.argtypes = [vp, ctypes.c_int, ctypes.c_double]
    return lib, ""


def unavailable() -> str:
    """Why the compiled sub-step is not used ('' when it can be)."""
    return _library()[1]


class NativeTanh:
    """Integrator.tanh and Integrator.mass for one model, compiled. Its buffers belong to the
    library (numpy views on them); one thread at a time steps it, as its plant."""

    def __init__(self, lib: ctypes.CDLL, handle: int) -> None:
        self._lib, self._handle = lib, handle
        nq, nv = lib.nbc_nq(handle), lib.nbc_nv(handle)

        def view(which: int, shape: tuple[int, ...]) -> np.ndarray:
            return np.ctypeslib.as_array(lib.nbc_buffer(handle, which), shape=shape)

        self._q, self._v, self._tau = view(_BUFFER_Q, (nq,)), view(_BUFFER_V, (nv,)), view(_BUFFER_TAU, (nv,))
        self._M = view(_BUFFER_M, (nv * nv,)).reshape((nv, nv), order="F")  # Eigen is column-major
        self._mass, self._tanh = lib.nbc_mass, lib.nbc_tanh

    @classmethod
    def create(cls, model: pin.Model, *, viscous: np.ndarray, coulomb: np.ndarray,
               coulomb_velocity: float, reference=None) -> tuple[NativeTanh | None, str]:
        """The compiled sub-stepper of `model`, or None and why not. With `reference` (the
        numpy Integrator of the same model) it must agree with it on one sample from a moving
        state to CHECK_TOLERANCE, or it is refused."""
        lib, why = _library()
        if lib is None:
            return None, why
        fv, fc = (np.ascontiguousarray(x, dtype=float) for x in (viscous, coulomb))
        blob = model.saveToString().encode()
        error = ctypes.create_string_buffer(512)
        dp = ctypes.POINTER(ctypes.c_double)
        handle = lib.nbc_create(blob, len(blob), fv.ctypes.data_as(dp), fc.ctypes.data_as(dp),
                                float(coulomb_velocity), error, len(error))
        if not handle:
            return None, f"the model did not load in the library ({error.value.decode(errors='replace')})"
        native = cls(lib, handle)
        if reference is not None:
            why = native._disagreement(reference)
            if why:
                return None, why
        return native, ""

    def __del__(self) -> None:
        handle, self._handle = getattr(self, "_handle", None), None
        if handle:
            self._lib.nbc_destroy(handle)

    def mass(self, q: np.ndarray) -> np.ndarray:
        """M(q), full symmetric (a copy)."""
        self._q[:] = q
        self._mass(self._handle)
        return self._M.copy()

    def tanh(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, substeps: int, h: float,
             M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Integrator.tanh: the same sub-steps, the same operations in the same order."""
        self._q[:] = q
        self._v[:] = v
        self._tau[:] = tau
        self._M[:] = M
        self._tanh(self._handle, substeps, h)
        return self._q.copy(), self._v.copy()

    def _disagreement(self, reference) -> str:
        """'' when one sample here equals the Python path's to CHECK_TOLERANCE, else the figures."""
        n = reference.model.nv
        ramp = np.linspace(0.3, 0.9, n)
        q, v, tau = ramp - 0.5, 1.5 * ramp, 4.0 * ramp
        M = reference.mass(q)
        expected_q, expected_v = reference.tanh(q, v, tau, 10, 2.5e-4, M)
        got_M = self.mass(q)
        got_q, got_v = self.tanh(q, v, tau, 10, 2.5e-4, M)
        for name, got, want in (("M", got_M, M), ("q", got_q, expected_q), ("v", got_v, expected_v)):
            error = float(np.max(np.abs(got - want)) / max(1.0, float(np.max(np.abs(want)))))
            if not error <= CHECK_TOLERANCE:
                return (f"the library disagrees with the Python path on {name} by {error:.3g} "
                        f"(relative; at most {CHECK_TOLERANCE:g} is accepted)")
        return ""

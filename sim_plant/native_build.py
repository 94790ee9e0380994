"""Where the plant's compiled sub-step (sim_plant/native/substep.cpp) is built, and the
command that builds it: no numpy and no Pinocchio imported, so that `make`'s check that the
library is there (tools/build_native.py, every `make setup`) costs a fraction of a second.
sim_plant/native.py loads it.
"""
from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.util
import os
import sys
from pathlib import Path

SOURCE = Path(__file__).resolve().with_name("native") / "substep.cpp"
DIR_VARIABLE = "NBC_NATIVE_DIR"   # where the library is built and looked for (default: the environment's lib/)
SWITCH_VARIABLE = "NBC_NATIVE"    # "0": always the Python path
# the compile definitions Pinocchio's CMake package exports (pinocchioTargets.cmake)
DEFINES = ("BOOST_MPL_LIMIT_LIST_SIZE=30", "BOOST_MPL_LIMIT_VECTOR_SIZE=30",
           "BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", "BOOST_FUSION_INVOKE_MAX_ARITY=12")


def cmeel_prefix() -> Path:
    """The folder Pinocchio's wheel (and cmeel-eigen's) install headers and libraries into."""
    spec = importlib.util.find_spec("pinocchio")   # found, not imported
    if spec is None or spec.origin is None:
        raise importlib.metadata.PackageNotFoundError("pinocchio")
    return Path(spec.origin).resolve().parents[4]


def compile_command(output: Path) -> list[str]:
    """The g++ command that builds the library from SOURCE (header-only use of Pinocchio: nothing
    of libpinocchio's binary interface is relied on, only its serialization format)."""
    prefix = cmeel_prefix()
    return ["g++", "-O2", "-DNDEBUG", "-std=c++17", "-fPIC", "-shared", "-w",
            f"-I{prefix / 'include' / 'eigen3'}", f"-I{prefix / 'include'}",
            *(f"-D{d}" for d in DEFINES), str(SOURCE), "-o", str(output),
            f"-L{prefix / 'lib'}", "-lboost_serialization", f"-Wl,-rpath,{prefix / 'lib'}"]


def library_path() -> Path:
    """Where this source, on this Pinocchio, is built: <dir>/substep-<digest>.so. The digest
    is of the source's text, not of where it lies: two checkouts of one source on one
    environment share the library (a build in one removes the libraries of other sources)."""
    digest = hashlib.sha256()
    digest.update(SOURCE.read_bytes())
    digest.update(importlib.metadata.version("pin").encode())
    digest.update(" ".join(compile_command(Path("out"))).replace(str(SOURCE), SOURCE.name).encode())
    folder = Path(os.environ.get(DIR_VARIABLE) or Path(sys.prefix) / "lib" / "nbc_native")
    return folder / f"substep-{digest.hexdigest()[:16]}.so"

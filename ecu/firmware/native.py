"""The generated C control task, compiled once per source into the user cache and run through ctypes.

``NativeFftcController`` is a drop-in for ``FixedPointFftcController`` (``--arith c``): the same
raw inputs go in (``fftc_fixed.raw_inputs``), the C's integers come out and become the same
``ControlOutputs`` (``fftc_fixed.control_outputs``). The library is keyed by a hash of its sources
and flags, so a new calibration or a changed template builds anew and nothing stale is loaded.

The cache is not trusted: its key is computable, so anyone who can write there could plant a
library whose constructor runs at load. A cached library is loaded only from folders owned by the
user and writable by no one else, as a regular file whose SHA-256 matches the one recorded beside
it when this code built it; anything else is rebuilt, with one line saying so, and a cache that
others may write is not used at all (the task is built in a private temporary folder).
"""

from __future__ import annotations

import atexit
import ctypes
import hashlib
import os
import shlex
import shutil
import stat
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from etv_hil.ecu.calibration import EcuCalibration
from etv_hil.ecu.files import CACHE_ENVIRONMENT, user_cache_root
from etv_hil.ecu.firmware.generate import (
    FAULT_KINDS,
    INPUT_FIELDS,
    OUTPUT_FIELDS,
    STATE_FIELDS,
    firmware_sources,
    reference_law,
    sources_hash,
)
from etv_hil.ecu.laws import fftc_fixed
from etv_hil.ecu.laws.fftc import FFTC_VARIANTS
from etv_hil.ecu.laws.fixed_point import to_fixed
from etv_hil.ecu.laws.interface import ControlInputs, ControlOutputs

STRICT_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")
LIBRARY_FLAGS = (*STRICT_FLAGS, "-O2", "-fPIC", "-shared")
COMPILERS = ("cc", "gcc", "clang")
LIBRARY_NAME = "libetv_fftc.so"
DIGEST_NAME = f"{LIBRARY_NAME}.sha256"
"""Beside the library: the SHA-256 of the library as it was built."""


class CompilerMissingError(RuntimeError):
    """No C compiler to build the control task with."""


class FirmwareBuildError(RuntimeError):
    """The compiler rejected the generated sources."""


class FirmwareCacheError(ValueError):
    """The firmware cache folder cannot be used (``$ETV_HIL_CACHE_DIR`` names a file, ...)."""


def c_compiler() -> str:
    """``$CC``, else the first of cc, gcc, clang on the PATH."""
    configured = os.environ.get("CC")
    if configured:
        if shutil.which(shlex.split(configured)[0]) is None:
            raise CompilerMissingError(f"--arith c: the C compiler $CC={configured!r} is not found")
        return configured
    for name in COMPILERS:
        if shutil.which(name):
            return name
    raise CompilerMissingError("--arith c: no C compiler found (cc, gcc or clang on the PATH, or $CC)")


def cache_dir() -> Path:
    """Where the libraries go: ``firmware`` in the user cache (``ecu.files.user_cache_root``)."""
    return user_cache_root() / "firmware"


def write_sources(sources: dict[str, str], folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in sources.items():
        (folder / name).write_text(text)


def compile_library(
    sources: dict[str, str],
    folder: Path,
    compiler: str,
    extra_flags: tuple[str, ...] = (),
    name: str = LIBRARY_NAME,
    what: str = "the generated control task",
) -> Path:
    """Build the shared library ``name`` of ``sources`` in ``folder`` (written there first);
    ``extra_flags`` come after the sources (libraries such as ``-lm`` must)."""
    write_sources(sources, folder)
    library = folder / name
    units = [str(folder / unit) for unit in sources if unit.endswith(".c")]
    command = [*shlex.split(compiler), *LIBRARY_FLAGS, "-o", str(library), *units, *extra_flags]
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        first = (result.stderr.strip().splitlines() or ["no output"])[0]
        raise FirmwareBuildError(f"--arith c: {compiler} failed on {what}: {first}")
    return library


def _file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _private(path: Path, directory: bool) -> bool:
    """Owned by this user, not a link, of the expected kind, writable by no one else."""
    try:
        status = os.lstat(path)
    except OSError:
        return False
    kind = stat.S_ISDIR(status.st_mode) if directory else stat.S_ISREG(status.st_mode)
    return kind and status.st_uid == os.getuid() and not status.st_mode & (stat.S_IWGRP | stat.S_IWOTH)


def _untrusted(folder: Path, name: str = LIBRARY_NAME) -> str | None:
    """Why the library ``name`` cached in ``folder`` must not be loaded, or None."""
    library, digest = folder / name, folder / f"{name}.sha256"
    if not _private(folder, True) or not _private(library, False) or not _private(digest, False):
        return "not a private regular file of this user"
    try:
        if digest.read_text().strip() != _file_digest(library):
            return "its content is not what was built"
    except OSError as exc:
        return f"unreadable ({exc.strerror})"
    return None


def _cache_base() -> Path:
    base = cache_dir()
    try:
        base.mkdir(parents=True, exist_ok=True, mode=0o700)
    except OSError as exc:
        where = (
            f"${CACHE_ENVIRONMENT}={os.environ[CACHE_ENVIRONMENT]}"
            if CACHE_ENVIRONMENT in os.environ
            else base
        )
        raise FirmwareCacheError(
            f"--arith c: cannot use the firmware cache {where}: {exc.strerror}"
        ) from None
    return base


def _build(sources: dict[str, str], folder: Path, compiler: str, build: LibraryBuild | None = None) -> Path:
    """Build into ``folder`` and record the library's digest beside it."""
    build = build or LibraryBuild()
    library = folder / build.name
    digest_name = f"{build.name}.sha256"
    # each process builds in a folder of its own and renames the results into place: processes
    # starting together (compare --workers) never read sources or a library another is writing
    with tempfile.TemporaryDirectory(dir=folder) as temporary:
        built = compile_library(sources, Path(temporary), compiler, build.extra_flags, build.name, build.what)
        digest = Path(temporary) / digest_name
        digest.write_text(_file_digest(built) + "\n")
        os.replace(built, library)
        os.replace(digest, folder / digest_name)
    return library


def _say(message: str) -> None:
    print(f"etv-hil: {message}", file=sys.stderr, flush=True)


def library_for(calibration: EcuCalibration) -> Path:
    """The compiled control task for ``calibration``, built at first use."""
    return cached_library(firmware_sources(calibration))


@dataclass(frozen=True)
class LibraryBuild:
    """What a cached library is: its file name, the flags after its sources, what it is (for
    messages)."""

    name: str = LIBRARY_NAME
    extra_flags: tuple[str, ...] = ()
    what: str = "the generated control task"


def cached_library(sources: dict[str, str], build: LibraryBuild | None = None) -> Path:
    """The shared library of ``sources`` from the user cache (keyed by the sources, the compiler
    and the flags), built at first use, loaded only if it is the one this code built."""
    build = build or LibraryBuild()
    compiler = c_compiler()
    flags = " ".join((compiler, *LIBRARY_FLAGS, *build.extra_flags))
    key = sources_hash({**sources, "flags": flags})[:16]
    base = _cache_base()
    folder = base / key
    if not _private(base, True) or (os.path.lexists(folder) and not _private(folder, True)):
        # others may have written here: build this process's own copy where no one else can
        _say(f"the firmware cache {folder} is not private to this user: building in a private folder")
        private = Path(tempfile.mkdtemp(prefix="etv-hil-firmware-"))
        atexit.register(shutil.rmtree, private, ignore_errors=True)
        return _build(sources, private, compiler, build)
    folder.mkdir(mode=0o700, exist_ok=True)
    library = folder / build.name
    if os.path.lexists(library):
        reason = _untrusted(folder, build.name)
        if reason is None:
            return library
        _say(f"the cached {build.what} {library} is not the one etv-hil built ({reason}): rebuilding")
        if library.is_dir() and not library.is_symlink():
            shutil.rmtree(library)
        else:
            library.unlink()
    return _build(sources, folder, compiler, build)


class _Library:
    """The ctypes view of one loaded library."""

    def __init__(self, path: Path) -> None:
        lib = ctypes.CDLL(str(path))
        self.state_size = lib.etv_fftc_state_size
        self.state_size.restype = ctypes.c_size_t
        if lib.etv_fftc_state_fields() != len(STATE_FIELDS):
            raise FirmwareBuildError(f"{path}: the library's state does not match this etv-hil")
        self.reset = lib.etv_fftc_reset
        self.reset.argtypes = (ctypes.c_void_p, ctypes.c_int, ctypes.c_int32)
        self.reset.restype = None
        self.run = lib.etv_fftc_run
        self.run.argtypes = (
            ctypes.c_void_p,
            ctypes.c_void_p,
            ctypes.c_size_t,
            ctypes.c_void_p,
            ctypes.c_void_p,
        )
        self.run.restype = None
        # The per-period call: the same entry without argtypes (its arguments are ctypes objects
        # already), which saves their conversion, a third of the call's cost.
        self.run_unchecked = lib["etv_fftc_run"]
        self.run_unchecked.restype = None
        self.state_vector = lib.etv_fftc_state_vector
        self.state_vector.argtypes = (ctypes.c_void_p, ctypes.c_void_p)
        self.state_vector.restype = None


_LOADED: dict[Path, _Library] = {}


def load(path: Path) -> _Library:
    if path not in _LOADED:
        _LOADED[path] = _Library(path)
    return _LOADED[path]


class NativeFftcController:
    """The generated C task behind the control-task interface (``ecu.laws.interface``)."""

    def __init__(
        self, calibration: EcuCalibration, controller: str = "fftc", library: Path | None = None
    ) -> None:
        law = reference_law(calibration, controller)
        self._law = law
        self.controller_type = law.controller_type
        self.period_s = calibration.period_s
        self._variant = FFTC_VARIANTS[controller].c_variant
        self._lib = load(library or library_for(calibration))
        self._state = ctypes.create_string_buffer(self._lib.state_size())
        # ctypes arrays, not numpy: a period's slice assignment and read-back cost less
        self._inputs = (ctypes.c_int32 * len(INPUT_FIELDS))()
        self._outputs = (ctypes.c_int64 * len(OUTPUT_FIELDS))()
        self._one_period = ctypes.c_size_t(1)
        self.reset(calibration.fftc.model.theta0_rad)

    def reset(self, angle_rad: float) -> None:
        self._lib.reset(self._state, self._variant, to_fixed(angle_rad, fftc_fixed.Z))

    def run(self, inputs: np.ndarray, with_states: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """``len(inputs)`` periods in one call: rows of ``INPUT_FIELDS`` in, rows of
        ``OUTPUT_FIELDS`` (and of ``STATE_FIELDS`` after each period) out."""
        rows = np.ascontiguousarray(inputs, dtype=np.int32).reshape(-1, len(INPUT_FIELDS))
        outputs = np.zeros((len(rows), len(OUTPUT_FIELDS)), dtype=np.int64)
        states = np.zeros((len(rows), len(STATE_FIELDS)), dtype=np.int64) if with_states else None
        self._lib.run(
            self._state,
            rows.ctypes.data,
            len(rows),
            outputs.ctypes.data,
            None if states is None else states.ctypes.data,
        )
        return outputs, states

    def state(self) -> np.ndarray:
        vector = np.zeros(len(STATE_FIELDS), dtype=np.int64)
        self._lib.state_vector(self._state, vector.ctypes.data)
        return vector

    def step(self, inputs: ControlInputs) -> ControlOutputs:
        self._inputs[:] = input_row(*fftc_fixed.raw_inputs(inputs))
        self._lib.run_unchecked(self._state, self._inputs, self._one_period, self._outputs, None)
        o = self._outputs[:]
        return fftc_fixed.control_outputs(
            duty_raw=o[0],
            angle_raw=o[1],
            speed_raw=o[2],
            fault_raw=o[3],
            additive_raw=o[4],
            disturbance_raw=o[5],
            residual_raw=o[6],
            effectiveness_raw=o[7],
            detected=bool(o[8]),
            kind=FAULT_KINDS[o[9]],
            threshold_raw=o[10],
            **self._law.identified(o[11], o[12]),
        )


def input_row(
    tps1_counts: int,
    tps2_counts: int,
    current_raw: int,
    target_raw: int,
    supply_raw: int,
    target_fresh: bool,
    applied_duty_raw: int | None,
) -> tuple[int, ...]:
    """One period's inputs in the order of ``INPUT_FIELDS``."""
    replay = applied_duty_raw is not None
    return (
        tps1_counts,
        tps2_counts,
        current_raw,
        target_raw,
        supply_raw,
        int(target_fresh),
        int(replay),
        applied_duty_raw if replay else 0,
    )

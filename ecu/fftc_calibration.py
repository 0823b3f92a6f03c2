"""The FFTC calibration the ECU runs: a versioned JSON file with a content hash and a certificate.

``etv-hil design`` writes it; the ECU loads it with ``load_fftc_calibration``, which refuses a file
whose format, hash, model or certificate does not check: the hash must match the content, the T-S
rules must be those of the named throttle profile at the stated period, and every LMI of the design
is rebuilt from the stored numbers (``ecu.lmi``) and must hold, with every vertex loop stable.
A calibration for the default profile and period ships in ``ecu/calibrations/``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ecu import lmi
from ecu.ts_model import DiscreteTSModel, TSModel
from plant_emulator.profiles import ProfileError, get_profile

FORMAT = "etv-hil/fftc-calibration"
VERSION = 1
CALIBRATION_DIR = Path(__file__).with_name("calibrations")
DEFAULT_CALIBRATION = CALIBRATION_DIR / "fftc-loh2013-1ms.json"
BOUND_TOLERANCE = 1e-6
"""Non-strict LMIs (ellipsoid, input bound) are active at the optimum; they may read -1e-9 or so."""
MODEL_TOLERANCE = 1e-9


class CalibrationError(ValueError):
    """A calibration the ECU must not run; the message names the file and the failed check."""


def content_hash(document: dict) -> str:
    """SHA-256 of the canonical JSON of everything but the hash itself."""
    content = {key: value for key, value in document.items() if key != "sha256"}
    return hashlib.sha256(json.dumps(content, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _arrays(values: list) -> list[np.ndarray]:
    return [np.asarray(v, dtype=float) for v in values]


@dataclass(frozen=True)
class FftcCalibration:
    """Everything the FFTC control law needs, as checked numbers."""

    source: str
    profile: str
    period_s: float
    supply_voltage_v: float
    model: TSModel
    a: list[np.ndarray]
    b: list[np.ndarray]
    controller_gains: list[np.ndarray]
    tracking_gains: list[np.ndarray]
    fault_compensation: list[float]
    observer_state_gains: list[np.ndarray]
    observer_fault_gains: list[np.ndarray]
    document: dict


def _require(condition: bool, source: str, message: str) -> None:
    if not condition:
        raise CalibrationError(f"{source}: {message}")


def verify(document: dict, source: str) -> FftcCalibration:
    """Check a calibration document completely; return it as numbers."""
    _require(
        document.get("format") == FORMAT, source, f"not an {FORMAT} file (format={document.get('format')!r})"
    )
    _require(
        document.get("version") == VERSION, source, f"version {document.get('version')!r}, expected {VERSION}"
    )
    _require(
        document.get("sha256") == content_hash(document), source, "content hash does not match (file changed)"
    )
    try:
        profile = get_profile(document["profile"])
        period = float(document["period_s"])
        model_data = document["model"]
        model = TSModel.from_parameters(profile, float(model_data["speed_limit_rad_s"]))
        rules = document["rules"]
        a, b = _arrays(rules["A"]), _arrays(rules["B"])
        controller, tracking, observer = document["controller"], document["tracking"], document["observer"]
        f_gains, g_gains = _arrays(controller["F"]), _arrays(tracking["G"])
        k_gains, l_gains = _arrays(observer["K"]), _arrays(observer["L"])
    except ProfileError as exc:
        raise CalibrationError(f"{source}: profile: {exc}") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise CalibrationError(f"{source}: missing or malformed entry {exc}") from None

    expected = DiscreteTSModel.from_model(model, period, samples=0)
    for index, (ai, bi) in enumerate(zip(a, b, strict=True)):
        _require(
            np.allclose(ai, expected.A[index], rtol=MODEL_TOLERANCE, atol=0)
            and np.allclose(bi, expected.B[index], rtol=MODEL_TOLERANCE, atol=0),
            source,
            f"rule {index + 1} is not the T-S model of profile {profile.name} at {period} s",
        )

    checks = certificate_checks(a, b, f_gains, g_gains, k_gains, l_gains, document)
    for name in ("controller", "tracking", "observer"):
        smallest = checks[f"{name}_min_eigenvalue"]
        _require(smallest > 0, source, f"{name} certificate fails: min eigenvalue {smallest:.3g} <= 0")
        _require(checks[f"{name}_max_spectral_radius"] < 1, source, f"{name} has an unstable vertex loop")
    for name in ("controller", "tracking"):
        bound = checks[f"{name}_min_bound_eigenvalue"]
        _require(bound >= -BOUND_TOLERANCE, source, f"{name} input bound fails: min eigenvalue {bound:.3g}")

    return FftcCalibration(
        source=source,
        profile=profile.name,
        period_s=period,
        supply_voltage_v=float(document["supply_voltage_v"]),
        model=model,
        a=a,
        b=b,
        controller_gains=f_gains,
        tracking_gains=g_gains,
        fault_compensation=[float(s) for s in document["fault_compensation"]["S"]],
        observer_state_gains=k_gains,
        observer_fault_gains=l_gains,
        document=document,
    )


def calibration_path(profile: str, period_s: float) -> Path:
    """The shipped calibration of a profile and period, named as ``etv-hil design`` names it."""
    path = CALIBRATION_DIR / f"fftc-{profile}-{period_s * 1e3:g}ms.json"
    if not path.is_file():
        raise CalibrationError(
            f"{path}: no FFTC calibration for profile {profile} at {period_s:g} s; "
            f"create it with `etv-hil design --profile {profile} --period {period_s:g} --out {path}`"
        )
    return path


def certificate_checks(
    a: list[np.ndarray],
    b: list[np.ndarray],
    controller_gains: list[np.ndarray],
    tracking_gains: list[np.ndarray],
    observer_state_gains: list[np.ndarray],
    observer_fault_gains: list[np.ndarray],
    document: dict,
) -> dict[str, float]:
    """The design's LMIs rebuilt from these numbers and the document's Lyapunov matrices: the
    smallest eigenvalue of each loop's LMIs (> 0 certifies), of its bounds, and its largest vertex
    spectral radius. Used on load and to re-certify quantised gains."""
    result: dict[str, float] = {}
    for name, gains in (("controller", controller_gains), ("tracking", tracking_gains)):
        section = document[name]
        certificate = lmi.state_feedback_certificate(
            a,
            b,
            gains,
            np.asarray(section["X"]),
            float(section["radius"]),
            False,
            float(document["supply_voltage_v"]),
            _arrays(section["region_points"]),
        )
        result[f"{name}_min_eigenvalue"] = certificate.min_eigenvalue
        result[f"{name}_min_bound_eigenvalue"] = certificate.min_bound_eigenvalue
        result[f"{name}_max_spectral_radius"] = max(certificate.vertex_spectral_radii)
    observer = document["observer"]
    gains = [
        np.vstack([k, fault]) for k, fault in zip(observer_state_gains, observer_fault_gains, strict=True)
    ]
    observed = lmi.observer_certificate(
        a, b, gains, np.asarray(observer["P"]), float(observer["center"]), float(observer["radius"])
    )
    result["observer_min_eigenvalue"] = observed.min_eigenvalue
    result["observer_max_spectral_radius"] = max(observed.vertex_spectral_radii)
    return result


def load_fftc_calibration(path: str | Path | None = None) -> FftcCalibration:
    path = Path(path) if path is not None else DEFAULT_CALIBRATION
    try:
        document = json.loads(path.read_text())
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read calibration: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(document, dict):
        raise CalibrationError(f"{path}: not a calibration document")
    return verify(document, str(path))

"""Vehicle classes: time constants and limits of the kinematic model.

The shipped classes are package data: ``companion/data/vehicles.yaml``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import yaml

from companion.errors import UserError
from companion.resources import data_path

#: The shipped parameter sets (package data, see :mod:`companion.resources`).
DEFAULT_VEHICLES_FILE = data_path("vehicles.yaml")


@dataclass(frozen=True)
class VehicleClass:
    """Model parameters of one UAV class (SI units, angles in radians).

    Attributes
    ----------
    name : str
    tau_gamma, tau_phi, tau_v : float
        Time constants of the flight-path angle, bank and speed responses [s] (eqs 6-8).
    v_min, v_max : float
        Speed limits [m/s]; ``v_min > 0`` keeps the turn rate g tan(phi) / v defined.
    phi_max : float
        Bank limit [rad].
    gamma_min, gamma_max : float
        Flight-path angle limits [rad] (negative = descending).
    vtol : bool
        Can take off and land vertically (a QuadPlane or a copter).
    frame : str
        The firmware that flies it: ``plane`` (ArduPlane, Q_ENABLE=0), ``quadplane``
        (ArduPlane, Q_ENABLE=1) or ``copter`` (ArduCopter); see
        :class:`companion.mavlink.frames.Frame`.
    """

    name: str
    tau_gamma: float
    tau_phi: float
    tau_v: float
    v_min: float
    v_max: float
    phi_max: float
    gamma_min: float
    gamma_max: float
    description: str = ""
    vtol: bool = False
    frame: str = "plane"


_FIELDS = ("tau_gamma_s", "tau_phi_s", "tau_v_s", "v_min_mps", "v_max_mps", "phi_max_deg",
           "gamma_max_deg", "gamma_min_deg")


def load_vehicle_classes(path: str | os.PathLike | None = None) -> dict[str, VehicleClass]:
    """Read and check a vehicle-class file.

    Raises
    ------
    UserError
        Missing file, bad YAML, a missing/non-numeric field, a time constant or speed <= 0,
        v_min >= v_max, bank outside (0, 90) deg, gamma_min >= 0 or gamma_max <= 0.
    """
    p = Path(path) if path is not None else DEFAULT_VEHICLES_FILE
    if not p.is_file():
        raise UserError(f"{p}: no such file")
    try:
        doc = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise UserError(f"{p}: not valid YAML ({str(exc).splitlines()[0]})") from None
    classes = doc.get("classes") if isinstance(doc, dict) else None
    if not isinstance(classes, dict) or not classes:
        raise UserError(f"{p}: classes: expected a mapping of class name to parameters")
    return {name: _parse(p, str(name), spec) for name, spec in classes.items()}


def _parse(p: Path, name: str, spec: object) -> VehicleClass:
    where = f"{p}: classes.{name}"
    if not isinstance(spec, dict):
        raise UserError(f"{where}: expected a mapping")
    values: dict[str, float] = {}
    for key in _FIELDS:
        raw = spec.get(key)
        if isinstance(raw, bool) or not isinstance(raw, int | float) or not math.isfinite(raw):
            raise UserError(f"{where}.{key}: expected a finite number, got {raw!r}")
        values[key] = float(raw)
    for key in ("tau_gamma_s", "tau_phi_s", "tau_v_s", "v_min_mps"):
        if values[key] <= 0:
            raise UserError(f"{where}.{key}: must be > 0, got {values[key]}")
    if values["v_max_mps"] <= values["v_min_mps"]:
        raise UserError(f"{where}.v_max_mps: must exceed v_min_mps ({values['v_min_mps']})")
    if not 0 < values["phi_max_deg"] < 90:
        raise UserError(f"{where}.phi_max_deg: must be in (0, 90), got {values['phi_max_deg']}")
    if not 0 < values["gamma_max_deg"] < 90:
        raise UserError(f"{where}.gamma_max_deg: must be in (0, 90)")
    if not -90 < values["gamma_min_deg"] < 0:
        raise UserError(f"{where}.gamma_min_deg: must be in (-90, 0)")
    frame = _frame(where, spec)
    return VehicleClass(
        name=name,
        tau_gamma=values["tau_gamma_s"],
        tau_phi=values["tau_phi_s"],
        tau_v=values["tau_v_s"],
        v_min=values["v_min_mps"],
        v_max=values["v_max_mps"],
        phi_max=math.radians(values["phi_max_deg"]),
        gamma_min=math.radians(values["gamma_min_deg"]),
        gamma_max=math.radians(values["gamma_max_deg"]),
        description=str(spec.get("description", "")),
        vtol=frame != "plane",
        frame=frame,
    )


FRAMES = ("plane", "quadplane", "copter")
#: The shipped class each frame flies as when a run picks the frame (``--frame``).
FRAME_CLASSES = {"plane": "fixed-wing-small", "quadplane": "quadplane-small",
                 "copter": "multirotor-delivery"}


def _frame(where: str, spec: dict) -> str:
    """``frame:``, or from the older ``vtol:`` flag (true = a QuadPlane); both must agree."""
    vtol = _flag(where, spec, "vtol") if "vtol" in spec else None
    frame = spec.get("frame")
    if frame is None:
        return "quadplane" if vtol else "plane"
    if frame not in FRAMES:
        raise UserError(f"{where}.frame: expected one of {', '.join(FRAMES)}, got {frame!r}")
    if vtol is not None and vtol != (frame != "plane"):
        raise UserError(f"{where}.vtol: {vtol} contradicts frame {frame}")
    return frame


def _flag(where: str, spec: dict, key: str) -> bool:
    raw = spec.get(key, False)
    if not isinstance(raw, bool):
        raise UserError(f"{where}.{key}: expected true or false, got {raw!r}")
    return raw

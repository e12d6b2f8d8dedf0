"""Rerun rows sent as columns, for :class:`companion.telemetry.rerun_view.FleetView`: the
buffered rows of one entity (:class:`_Rows`, one ``send_columns`` call per batch) and packed
line strips as Rerun's Arrow array, both built without a Python loop over vehicles or strips."""

from __future__ import annotations

import time

import numpy as np
import pyarrow as pa
import rerun as rr

TIMELINE = "sim_time"


class _Rows:
    """Buffered rows of one entity: a time, an instance count and components per row, sent
    as one ``send_columns`` call (each row's components are arrays of its instances)."""

    def __init__(self, path: str, archetype, oldest) -> None:
        self.path = path
        self.archetype = archetype
        self.view_oldest = oldest  # told the wall time when the buffer stops being empty
        self.t: list[float] = []
        self.lengths: list[int] = []
        self.parts: dict[str, list] = {}
        self.wall0 = np.inf  # wall time of the oldest buffered row

    def __len__(self) -> int:
        return len(self.t)

    def add(self, t: float, n: int, **components) -> None:
        if not self.t:
            self.wall0 = time.monotonic()
            self.view_oldest(self.wall0)
        self.t.append(t)
        self.lengths.append(n)
        for name, value in components.items():
            self.parts.setdefault(name, []).append(value)

    def send(self, rec: rr.RecordingStream) -> None:
        if not self.t:
            return
        data = {name: _concat(parts) for name, parts in self.parts.items()}
        rec.send_columns(self.path, [rr.TimeColumn(TIMELINE, duration=np.array(self.t))],
                         _columns(self.archetype, _offsets(self.lengths), **data))
        self.t, self.lengths, self.parts, self.wall0 = [], [], {}, np.inf


def _offsets(lengths) -> np.ndarray:
    """(R + 1,) int32 row offsets of R rows of ``lengths`` instances."""
    out = np.zeros(len(lengths) + 1, np.int32)
    np.cumsum(lengths, out=out[1:])
    return out


def _columns(archetype, offsets: np.ndarray, **data) -> list[rr.ComponentColumn]:
    """Component columns of ``archetype`` with rows cut at ``offsets``: each component is
    converted once (``archetype.columns`` would also build unit offsets per instance)."""
    batches = archetype.from_fields(**data)
    return [rr.ComponentColumn(getattr(archetype, f"descriptor_{name}")(),
                               getattr(batches, name), offsets=offsets) for name in data]


def _concat(parts: list):
    if isinstance(parts[0], pa.Array):
        return pa.concat_arrays(parts)
    if isinstance(parts[0], np.ndarray):
        return np.concatenate(parts)
    return [x for p in parts for x in p]


_STRIP_TYPE = rr.components.LineStrip3DBatch._ARROW_DATATYPE
_EMPTY = (np.zeros((0, 3), np.float32), np.zeros(1, np.int32))


def _strips(points: np.ndarray, offsets: np.ndarray) -> pa.Array:
    """Packed strips ((P, 3) float32 points, (m + 1,) int32 offsets) as Rerun's LineStrip3D
    Arrow array, built without a Python loop over the strips."""
    inner = pa.FixedSizeListArray.from_arrays(
        np.ascontiguousarray(points, np.float32).reshape(-1), type=_STRIP_TYPE.value_type)
    return pa.ListArray.from_arrays(pa.array(offsets, pa.int32()), inner, type=_STRIP_TYPE)

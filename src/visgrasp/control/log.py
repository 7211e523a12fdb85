"""GraspLog: the time series of one controlled grasp, serialisable to JSON and CSV.

Written by SlipController for plots and trial statistics; one row per control period (phase,
slip flag, commanded and measured efforts, FSR forces) plus the events (clamps, slips, faults).
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

from pydantic import Field

from ..errors import InputError
from ..records import GraspPlan, Record


class LogEvent(Record):
    """One event of a grasp: a phase change, a slip, a force step, a clamp, a fault."""

    t_s: float
    kind: str
    message: str


class GraspLog(Record):
    """Columns of a grasp: ``t_s[k]``, ``phase[k]``, ``slip[k]``, ``command[k][a]``, ``effort[k][a]``,
    ``fsr[k][f]`` (a: actuator of ``actuator_names``, f: finger of ``fsr_fingers``).

    Measured values that were not finite (a broken sensor) are stored as None.
    """

    schema_version: str = "1"
    mode: str
    grasp_type: str
    actuator_names: list[str]
    actuator_units: list[str]
    fsr_fingers: list[str]
    contact_fingers: list[str]
    period_s: float
    plan: GraspPlan | None = None
    initial_targets: list[float]
    effort_caps: list[float]
    t_s: list[float] = Field(default_factory=list)
    phase: list[str] = Field(default_factory=list)
    slip: list[bool] = Field(default_factory=list)
    command: list[list[float]] = Field(default_factory=list)
    effort: list[list[float | None]] = Field(default_factory=list)
    fsr: list[list[float | None]] = Field(default_factory=list)
    events: list[LogEvent] = Field(default_factory=list)
    outcome: str = "unknown"  # held | lost | fault | aborted
    error: str | None = None
    slip_events: int = 0
    force_steps: int = 0
    cap_reached: bool = False
    final_targets: list[float] = Field(default_factory=list)
    peak_command: list[float] = Field(default_factory=list)
    overruns: int = 0

    def __len__(self) -> int:
        return len(self.t_s)

    def column(self, name: str, kind: str = "effort") -> list[float | None]:
        """One actuator's column of `effort` or `command` by actuator name."""
        if name not in self.actuator_names:
            raise InputError(f"no actuator '{name}' in this log; it has {self.actuator_names}")
        i = self.actuator_names.index(name)
        tables: dict[str, list[list[float]] | list[list[float | None]]]
        tables = {"effort": self.effort, "command": self.command}
        rows = tables.get(kind)
        if rows is None:
            raise InputError(f"column kind must be 'effort' or 'command', got {kind!r}")
        return [r[i] for r in rows]

    def to_csv(self) -> str:
        """CSV with one row per sample: t_s, phase, slip, cmd_<actuator>..., eff_<actuator>..., fsr_<finger>..."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(
            ["t_s", "phase", "slip"]
            + [f"cmd_{n}" for n in self.actuator_names]
            + [f"eff_{n}" for n in self.actuator_names]
            + [f"fsr_{f}" for f in self.fsr_fingers]
        )
        for k in range(len(self.t_s)):
            w.writerow(
                [f"{self.t_s[k]:.6f}", self.phase[k], int(self.slip[k])]
                + [f"{v:.5g}" for v in self.command[k]]
                + ["" if v is None else f"{v:.5g}" for v in self.effort[k]]
                + ["" if v is None else f"{v:.5g}" for v in self.fsr[k]]
            )
        return buf.getvalue()

    @staticmethod
    def rows_from_csv(text: str) -> list[dict[str, str]]:
        return list(csv.DictReader(io.StringIO(text)))

    def write(self, path: str | Path) -> Path:
        """Write as .json or .csv (chosen by the suffix)."""
        p = Path(path)
        if p.suffix.lower() == ".json":
            p.write_text(self.to_json(), encoding="utf-8")
        elif p.suffix.lower() == ".csv":
            p.write_text(self.to_csv(), encoding="utf-8")
        else:
            raise InputError(f"grasp log file must end in .json or .csv, got '{p.suffix}': {p}")
        return p


def finite_or_none(values) -> list[float | None]:
    return [float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None for v in values]

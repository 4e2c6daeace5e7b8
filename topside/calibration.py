"""The arm's zero, kept in a file so that a restarted topside carries on where the arm stands.

Zeroing (``topside zero``, arm straight) records each IMU's mounting rotation, the base frame and the
servo positions at which every tendon has its zero length. Taken again after a restart, with the arm
bent wherever the last process left it, a zero would be wrong by that bend and every later estimate
with it. So the node writes what it recorded to ``safety.calibration_file`` (``topside run
--calibration FILE``) and, on start, takes it back instead: the first valid IMU batch gives the
configuration, the servos' present positions the tendon lengths, and the arm is held there.

The file is JSON, written atomically (a temporary file renamed over it). It stays valid while the
servos stay powered: a power cycle renumbers their positions within one turn, and the tendon lengths
found from a stale zero then lie outside the travel limits, which the node refuses (zero again).
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

VERSION = 1


class CalibrationError(ValueError):
    """A calibration file that cannot be used, with the reason."""


def save_calibration(path: str | Path, calibration: dict[str, Any]) -> None:
    """Write ``calibration`` (JSON-able) to ``path`` atomically, with the version and the time."""
    path = Path(path)
    data = {"version": VERSION, "saved_unix_s": time.time(), **calibration}
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_calibration(path: str | Path, *, expect: dict[str, Any]) -> dict[str, Any]:
    """The calibration in ``path``; ``expect`` maps keys (arm id, servo ids, ...) to the values this
    arm has. Raises ``CalibrationError`` naming what does not fit, ``FileNotFoundError`` if absent."""
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read: {exc}") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"{path}: not JSON: {exc}") from exc
    if not isinstance(data, dict) or data.get("version") != VERSION:
        raise CalibrationError(f"{path}: not a version {VERSION} calibration file")
    for key, value in expect.items():
        if key not in data:
            raise CalibrationError(f"{path}: no {key!r}")
        if data[key] != value:
            raise CalibrationError(f"{path}: {key} is {data[key]!r}, this arm has {value!r}")
    return data

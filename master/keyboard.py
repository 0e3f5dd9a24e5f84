"""A person as the setpoint source: arrow keys push, pull and rotate, like the paper's knob.

``Up`` pushes the catheter by ``step_mm``, ``Down`` pulls it back, ``Right`` / ``Left`` rotate it
by ``step_deg``, ``0`` returns both to zero and ``q`` ends the session. The terminal is put in
cbreak mode (keys arrive one by one, no echo) and restored on exit, even on a signal.

The source is polled by the master loop (``poll()`` never blocks) and records every target with
the time it was set, so ``value(t)`` answers for any past ``t`` (the probe measures the run
afterwards) and each held target becomes an evaluation window for the metrics.

Example:
    >>> import os
    >>> r, w = os.pipe()
    >>> src = KeyboardSource(r, step_mm=0.1, raw=False)
    >>> _ = os.write(w, b"\\x1b[A\\x1b[A\\x1b[D")   # up, up, left
    >>> src.poll(1.0)
    True
    >>> [round(v, 6) for v in src.value(1.0)]
    [0.0002, -0.087266]
"""

from __future__ import annotations

import math
import os
import select
import termios
import tty

from master.setpoints import MAX_POSITION_M, MAX_ROTATION_RAD, SetpointError, SetpointSource

KEYS = {
    b"\x1b[A": ("axial", +1), b"\x1bOA": ("axial", +1),
    b"\x1b[B": ("axial", -1), b"\x1bOB": ("axial", -1),
    b"\x1b[C": ("rotation", +1), b"\x1bOC": ("rotation", +1),
    b"\x1b[D": ("rotation", -1), b"\x1bOD": ("rotation", -1),
}


class KeyboardSource(SetpointSource):
    """Setpoints from arrow keys on a terminal file descriptor (a source that grows as keys
    are pressed)."""

    kind = "keyboard"

    def __init__(self, fd: int = 0, *, step_mm: float = 0.05, step_deg: float = 5.0,
                 raw: bool = True) -> None:
        for name, v, hi in (("step_mm", step_mm, 10.0), ("step_deg", step_deg, 90.0)):
            if not (math.isfinite(v) and 0 < v <= hi):
                raise SetpointError(f"keyboard {name} = {v!r}: expected in (0, {hi:g}]")
        super().__init__([0.0], [0.0], [0.0], math.inf)
        self.fd = fd
        self.step = {"axial": step_mm * 1e-3, "rotation": math.radians(step_deg)}
        self.target = {"axial": 0.0, "rotation": 0.0}
        self.quit = False
        self._buf = b""
        self._saved = None
        if raw and os.isatty(fd):
            self._saved = termios.tcgetattr(fd)
            tty.setcbreak(fd)

    def restore(self) -> None:
        """Give the terminal back as it was."""
        if self._saved is not None:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            self._saved = None

    def poll(self, t: float) -> bool:
        """Read pending keys (never blocks); return whether the target changed."""
        changed = False
        while select.select([self.fd], [], [], 0)[0]:
            chunk = os.read(self.fd, 64)
            if not chunk:
                break
            self._buf += chunk
        while self._buf:
            seq = next((k for k in KEYS if self._buf.startswith(k)), None)
            if seq is not None:
                axis, sign = KEYS[seq]
                lim = MAX_POSITION_M if axis == "axial" else MAX_ROTATION_RAD
                v = self.target[axis] + sign * self.step[axis]
                self.target[axis] = max(-lim, min(lim, v))
                self._buf = self._buf[len(seq):]
                changed = True
            elif self._buf[:1] == b"\x1b" and len(self._buf) < 3:
                break  # an escape sequence still arriving
            else:
                ch, self._buf = self._buf[:1], self._buf[1:]
                if ch in (b"q", b"Q", b"\x03"):
                    self.quit = True
                elif ch == b"0":
                    self.target = {"axial": 0.0, "rotation": 0.0}
                    changed = True
        if changed:
            self._times.append(t)
            self._axial.append(self.target["axial"])
            self._rot.append(self.target["rotation"])
        return changed

    def windows(self) -> list[tuple[float, float]]:
        """One window per target held until the next key (the last one is still open)."""
        ts = self._times
        return [(a, b) for a, b in zip(ts, ts[1:], strict=False) if b > a]

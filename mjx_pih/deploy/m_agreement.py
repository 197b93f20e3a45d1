"""Camera m against privileged m, step by step (diagnosis on the simulated robot only).

A deployment that fails with camera m but succeeds with privileged m (``--privileged-m``) is
failed by its camera pipeline; this says where. Every step's per-axis terms are compared on
the horizontal axes (x, y, and yaw when present; z's sign comes from the known hole height
in both), in three bins:

  ``missed``  a feature was not detected in one of the two images: camera m writes 0;
  ``small``   both detected, the move along this axis shorter than ``threshold`` (0.5 mm);
  ``large``   both detected, a longer move (what ``benchmarks.camera_agreement`` scores).

and the summed m of the step (what enters the context) by the same detection split.
NumPy only.
"""

from __future__ import annotations

import numpy as np

MM = 1e-3
BINS = ("missed", "small", "large")
TOTAL_SPLIT = ("missed", "detected")


class MotionAgreement:
    """Running counts of sign agreement and term error; mergeable across trials.

    Args:
      threshold: metres; a detected move at least this long is ``large``.
    """

    # Each cell holds (count, signs agreeing, sum |camera - privileged| in metres).
    def __init__(self, threshold: float = 0.5 * MM):
        self.threshold = threshold
        self.axes: list[str] | None = None  # set by the first step
        self.terms = np.zeros((0, len(BINS), 3))  # [axis, bin]
        self.total = np.zeros((len(TOTAL_SPLIT), 3))  # summed m, [missed | detected]

    def _set_axes(self, axes: list[str]) -> None:
        if self.axes is None:
            self.axes = list(axes)
            self.terms = np.zeros((len(axes), len(BINS), 3))
        elif axes != self.axes:
            raise ValueError(f"axes {axes} after {self.axes}")

    def add(self, camera_terms, privileged_terms, detected: bool) -> None:
        """One step: the per-axis terms (x, y, z[, yaw]) of both pipelines."""
        camera = np.asarray(camera_terms, np.float64)
        privileged = np.asarray(privileged_terms, np.float64)
        if camera.shape != privileged.shape or camera.shape not in ((3,), (4,)):
            raise ValueError(f"terms must both be (3,) or (4,), got {camera.shape} and "
                             f"{privileged.shape}")
        self._set_axes(["x", "y"] + (["yaw"] if camera.shape[0] == 4 else []))
        for a, i in enumerate((0, 1, 3)[: len(self.axes)]):
            if not detected:
                b = BINS.index("missed")
            else:
                b = BINS.index("large" if abs(privileged[i]) >= self.threshold else "small")
            self.terms[a, b] += _cell(camera[i], privileged[i])
        self.total[TOTAL_SPLIT.index("detected" if detected else "missed")] += _cell(
            camera.sum(), privileged.sum())

    def merge(self, other: MotionAgreement) -> MotionAgreement:
        """A new accumulator holding both (trials of one deployment)."""
        out = MotionAgreement(self.threshold)
        for part in (self, other):
            if part.axes is None:
                continue
            if out.axes is not None and part.axes != out.axes:
                raise ValueError(f"cannot merge axes {part.axes} into {out.axes}")
            out._set_axes(part.axes)
            out.terms = out.terms + part.terms
            out.total = out.total + part.total
        return out

    def summary(self) -> dict:
        """Per axis and bin: steps, sign agreement and mean |error| (mm); same for summed m."""
        def cell(c):
            n, agree, err = c
            return {"steps": int(n), "sign_agreement": agree / n if n else None,
                    "mean_abs_error_mm": err / n / MM if n else None}

        return {"threshold_mm": self.threshold / MM,
                "axes": {a: {b: cell(self.terms[i, j]) for j, b in enumerate(BINS)}
                         for i, a in enumerate(self.axes or [])},
                "summed_m": {k: cell(self.total[j]) for j, k in enumerate(TOTAL_SPLIT)}}


def _cell(camera: float, privileged: float) -> np.ndarray:
    """One step's contribution to a cell: (1, signs agree, |camera - privileged|)."""
    return np.array([1.0, float(np.sign(camera) == np.sign(privileged)),
                     abs(camera - privileged)])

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


class MotionAgreement:
    """Running counts of sign agreement and term error; mergeable across trials.

    Args:
      threshold: metres; a detected move at least this long is ``large``.
    """

    def __init__(self, threshold: float = 0.5 * MM):
        self.threshold = threshold
        self.axes: list[str] | None = None
        # [axis][bin] -> [count, signs agreeing, sum |camera - privileged| in metres]
        self.terms: dict[str, dict[str, list[float]]] = {}
        # detection split of the summed m: "missed" | "detected" -> same three sums
        self.total: dict[str, list[float]] = {k: [0, 0, 0.0] for k in ("missed", "detected")}

    def add(self, camera_terms, privileged_terms, detected: bool) -> None:
        """One step: the per-axis terms (x, y, z[, yaw]) of both pipelines."""
        camera = np.asarray(camera_terms, np.float64)
        privileged = np.asarray(privileged_terms, np.float64)
        if camera.shape != privileged.shape or camera.shape not in ((3,), (4,)):
            raise ValueError(f"terms must both be (3,) or (4,), got {camera.shape} and "
                             f"{privileged.shape}")
        axes = ["x", "y"] + (["yaw"] if camera.shape[0] == 4 else [])
        if self.axes is None:
            self.axes = axes
            self.terms = {a: {b: [0, 0, 0.0] for b in BINS} for a in axes}
        elif axes != self.axes:
            raise ValueError(f"axes {axes} after {self.axes}")
        for i, axis in zip((0, 1, 3), axes, strict=False):
            if not detected:
                b = "missed"
            else:
                b = "large" if abs(privileged[i]) >= self.threshold else "small"
            self._count(self.terms[axis][b], camera[i], privileged[i])
        self._count(self.total["detected" if detected else "missed"], camera.sum(),
                    privileged.sum())

    @staticmethod
    def _count(cell, camera: float, privileged: float) -> None:
        cell[0] += 1
        cell[1] += int(np.sign(camera) == np.sign(privileged))
        cell[2] += abs(camera - privileged)

    def merge(self, other: MotionAgreement) -> MotionAgreement:
        """A new accumulator holding both (trials of one deployment)."""
        out = MotionAgreement(self.threshold)
        for part in (self, other):
            if part.axes is None:
                continue
            if out.axes is None:
                out.axes = list(part.axes)
                out.terms = {a: {b: [0, 0, 0.0] for b in BINS} for a in part.axes}
            elif part.axes != out.axes:
                raise ValueError(f"cannot merge axes {part.axes} into {out.axes}")
            for a in part.axes:
                for b in BINS:
                    out.terms[a][b] = [x + y for x, y in zip(out.terms[a][b], part.terms[a][b],
                                                             strict=True)]
            for k in out.total:
                out.total[k] = [x + y for x, y in zip(out.total[k], part.total[k], strict=True)]
        return out

    def summary(self) -> dict:
        """Per axis and bin: steps, sign agreement and mean |error| (mm); same for summed m."""
        def cell(c):
            n, agree, err = c
            return {"steps": int(n), "sign_agreement": agree / n if n else None,
                    "mean_abs_error_mm": err / n / MM if n else None}

        return {"threshold_mm": self.threshold / MM,
                "axes": {a: {b: cell(self.terms[a][b]) for b in BINS} for a in self.axes or []},
                "summed_m": {k: cell(v) for k, v in self.total.items()}}

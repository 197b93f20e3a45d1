"""Settings of the OOD latent ascent (paper §IV-D): shared by the JAX loop and the NumPy runner.

No JAX here, so the robot side (``mjx_pih.deploy``) can validate its settings before any move.

L_OOD = −α₁ Σₙ prob(zₙ)·mₙ + α₂ Σ_d 1/σ_d² + α₃ Σ_d (μ_d − sg(μᵢ,d))²

The paper gives N = 100, the 7 000-step horizon and prob(zₙ) as the posterior's density; the
rest are measured choices. With the density the first term has no gradient on peg-in-hole
(a round's posterior starts several σ from its zₙ), so the defaults take the self-normalised
prob (``prob_form="normalised"``) with a wide posterior and a weak anchor: α 1 / 3 / 0.01,
Adam at 1e-3, 30 steps a round. On an H200, 20 trials a hole on three MP exports, it inserted
90 % of the 5–8 mm holes' trials and 43–59 % at 10–40 mm within 4 050 steps, where plain
adaptation got 50 % and 0–17 % (docs/decisions.md, "OOD latent ascent: the defaults"). mₙ
enters on the context's scale (a full step = 1); μᵢ, the mean the round's zₙ were drawn
from, anchors all of a round's steps; the exploration is one episode on one z ~ N(0, I).
"""

from __future__ import annotations

import dataclasses
import math

PROB_FORMS = ("density", "log", "normalised")
"""How prob(zₙ) enters L_OOD's first term (``OODConfig.prob_form``); index = traced code."""
POSTERIOR_CONTEXTS = ("round", "sampled", "explored")
"""Whose context gives L_OOD's posterior (``OODConfig.posterior_context``); index = code."""


@dataclasses.dataclass(frozen=True)
class OODConfig:
    """Weights, sample count, optimiser and budget of the latent ascent."""

    alpha_1: float = 1.0
    """α₁: weight of −Σₙ prob(zₙ)·mₙ, which pulls the posterior towards z of high m."""
    alpha_2: float = 3.0
    """α₂: weight of Σ_d 1/σ_d², which keeps the posterior wide enough to explore (with the
    density the first term also scales as 1/σ²; with ``prob_form="normalised"`` α₂ = 1–3
    holds σ at 1–3, which is what carries μ to 20–30 mm holes in a few rounds:
    docs/decisions.md, "OOD latent ascent")."""
    alpha_2_decay: float = 1.0
    """α₂'s factor per round: round r (0 first) weighs the width term α₂ · decay^r, so a
    wide posterior explores early and may narrow onto the hole later (1: constant, the
    paper; docs/decisions.md, "OOD latent ascent")."""
    alpha_3: float = 0.01
    """α₃: weight of Σ_d (μ_d − sg(μᵢ,d))², which keeps each round's move of μ small."""
    samples: int = 100
    """N: transitions collected per round, each with its own zₙ ~ current posterior (paper)."""
    baseline: bool = False
    """Subtract the round's mean m from every mₙ in the first term (not in the paper).

    Without it a round whose m are mostly negative — the policy moving away from a far
    hole — is minimised by moving the posterior off all its samples (prob(zₙ) → 0, the term
    → 0 from above), a jump in no particular direction that only α₃ limits. Measured on
    peg-in-hole (CPU, 16 trials at 5–20 mm,
    benchmarks/results/archive/ood_ascent_cpu/ood_ascent_cpu_sweep.json): with the density
    at α 1 / 1e-3 / 1 the median first term after a round's last step is −0.000, the
    posterior has left its samples. With the baseline only the z of above-average m
    attract."""
    prob_form: str = "normalised"
    """prob(zₙ) in the first term: the paper's "density", "log" density or "normalised"
    (density / its sum over the round); docs/decisions.md, "OOD latent ascent"."""
    posterior_context: str = "round"
    """L_OOD's posterior over the paper's "round" (its N new transitions), the "sampled"
    context (the one the zₙ's posterior came from) or the "explored" episode's (always);
    docs/decisions.md, "OOD latent ascent"."""
    learning_rate: float = 1e-3
    """Adam learning rate of the encoder copy (see the module notes)."""
    grad_steps: int = 30
    """Adam steps on L_OOD per round."""
    step_budget: int = 7_000
    """Most cumulative adaptation steps per trial, exploration included (the paper's horizon).
    The loop runs the exploration and the whole rounds of N that fit (``total_steps``): 6 950
    of 7 000 with 50-step episodes."""

    def __post_init__(self):
        for name in ("alpha_1", "alpha_2", "alpha_3", "learning_rate"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"OODConfig.{name} must be a finite number > 0, got {value!r}")
        decay = self.alpha_2_decay
        if not (isinstance(decay, (int, float)) and not isinstance(decay, bool)
                and math.isfinite(decay) and 0 < decay <= 1):
            raise ValueError(f"OODConfig.alpha_2_decay must be a number in (0, 1], "
                             f"got {decay!r}")
        if not isinstance(self.baseline, bool):
            raise ValueError(  # noqa: TRY004 - every bad setting is a ValueError
                f"OODConfig.baseline must be True or False, got {self.baseline!r}")
        for name, choices in (("prob_form", PROB_FORMS),
                              ("posterior_context", POSTERIOR_CONTEXTS)):
            if getattr(self, name) not in choices:
                raise ValueError(f"OODConfig.{name} must be one of {choices}, "
                                 f"got {getattr(self, name)!r}")
        for name in ("samples", "grad_steps", "step_budget"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"OODConfig.{name} must be an integer >= 1, got {value!r}")

    def alpha_2_at(self, round_index: int) -> float:
        """α₂ of round ``round_index`` (0: the first after the exploration)."""
        return self.alpha_2 * self.alpha_2_decay ** round_index

    def rounds(self, explore_steps: int) -> int:
        """Rounds of N samples that fit the budget after ``explore_steps`` of exploration.

        Raises:
          ValueError: the budget does not leave room for the exploration and one round.
        """
        if self.step_budget < explore_steps + self.samples:
            raise ValueError(
                f"OODConfig.step_budget={self.step_budget} leaves no round: exploration takes "
                f"{explore_steps} steps and a round samples={self.samples}")
        return (self.step_budget - explore_steps) // self.samples

    def total_steps(self, explore_steps: int) -> int:
        """Cumulative steps of the whole loop: the exploration and every full round of N
        (at most ``step_budget``: a part round is not run)."""
        return explore_steps + self.rounds(explore_steps) * self.samples


def sample_mask_of(mask, sample_mask, samples: int):
    """L_OOD's first-term sample weights, for both sides: ``sample_mask``, else the
    context's ``mask`` when the context is the round's (one row per sample).

    Raises:
      ValueError: the context mask has another length and no ``sample_mask`` is given.
    """
    if sample_mask is None and mask is not None and len(mask) != samples:
        raise ValueError(f"the context mask has {len(mask)} rows but there are {samples} "
                         "samples: pass sample_mask")
    return mask if sample_mask is None else sample_mask


def check_next_mask(mask, next_context, next_mask) -> None:
    """A round's next posterior over a masked context's other context needs its own mask.

    Raises:
      ValueError: ``next_context`` without ``next_mask`` while ``mask`` is given.
    """
    if next_context is not None and next_mask is None and mask is not None:
        raise ValueError("round_update: the context is masked: pass next_context's next_mask")

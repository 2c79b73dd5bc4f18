"""The population of simulated subjects the synthetic operator draws a person from.

A subject is one person: how fast they move, how quickly they react, which hand they
prefer, how much their hand trembles, how precisely they put a block down, how they
misjudge depth along the viewing axis (world y) and how often they hesitate. The same
``(subject_id, seed)`` always gives the same person, whatever the session seed is, so a
subject can be "recruited" for many sessions.

Positive quantities are drawn from log-normal distributions with the given mean and
standard deviation (so they stay positive and are right-skewed, as reaction times and
movement speeds are); the depth bias is normal (it has a sign); handedness is a coin
with ``left_handed_p``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

__all__ = ["PopulationParams", "Subject", "sample_subject", "lognormal_from_mean_sd"]


class PopulationParams(BaseModel):
    """Means and spreads of per-subject traits across the simulated population."""

    model_config = ConfigDict(extra="forbid")

    speed_mean_mps: float = Field(0.35, gt=0, description="Mean peak hand speed of a reach or transport, m/s.")
    speed_sd_mps: float = Field(0.08, ge=0, description="Between-subject sd of the peak hand speed, m/s.")
    ang_speed_mean_dps: float = Field(
        120.0, gt=0, description="Mean peak wrist rotation speed, deg/s (limits reorienting moves).")
    ang_speed_sd_dps: float = Field(25.0, ge=0, description="Between-subject sd of the peak wrist speed, deg/s.")
    reaction_mean_s: float = Field(0.45, gt=0, description="Mean reaction delay before a new movement, s.")
    reaction_sd_s: float = Field(0.12, ge=0, description="Between-subject sd of the reaction delay, s.")
    left_handed_p: float = Field(0.10, ge=0, le=1, description="Probability that a subject is left-handed.")
    tremor_mean_mm: float = Field(1.0, ge=0, description="Mean RMS hand tremor per axis, mm.")
    tremor_sd_mm: float = Field(0.4, ge=0, description="Between-subject sd of the RMS tremor, mm.")
    # Placement precision: calibrated against the paper's M1 errors (Table III Overall) in
    # session 12 (0.012 m / 4.0 deg -> 0.016 / 2.5), and again in session 25 for the native IK
    # (0.016 / 2.5 -> 0.014 / 2.0; docs/operator.md, Calibration).
    pos_sd_mean_m: float = Field(
        0.014, ge=0, description="Mean per-axis horizontal placement sd (before noise_scale), m.")
    pos_sd_sd_m: float = Field(0.0046, ge=0, description="Between-subject sd of the placement sd, m.")
    yaw_sd_mean_deg: float = Field(2.0, ge=0, description="Mean placement yaw sd (before noise_scale), deg.")
    yaw_sd_sd_deg: float = Field(0.75, ge=0, description="Between-subject sd of the placement yaw sd, deg.")
    depth_bias_mean_m: float = Field(
        0.0, description="Mean constant depth-perception bias along world y (+: too far away), m.")
    depth_bias_sd_m: float = Field(0.012, ge=0, description="Between-subject sd of the constant depth bias, m.")
    depth_noise_mean_m: float = Field(
        0.008, ge=0, description="Mean per-placement depth noise sd along world y (before noise_scale), m.")
    depth_noise_sd_m: float = Field(0.003, ge=0, description="Between-subject sd of the depth noise sd, m.")
    hesitation_mean_p: float = Field(
        0.15, ge=0, le=1, description="Mean probability of a pause during one transport.")
    hesitation_sd_p: float = Field(0.08, ge=0, description="Between-subject sd of the pause probability.")


@dataclass(frozen=True)
class Subject:
    """One simulated person (all traits fixed for the subject's sessions)."""

    subject_id: int
    handedness: str  # "right" or "left"
    peak_speed_mps: float
    peak_ang_speed_dps: float
    reaction_s: float
    tremor_mm: float
    pos_sd_m: float
    yaw_sd_deg: float
    depth_bias_m: float
    depth_noise_m: float
    hesitation_p: float

    def as_dict(self) -> dict:
        return asdict(self)


def lognormal_from_mean_sd(rng: np.random.Generator, mean: float, sd: float) -> float:
    """One draw from the log-normal distribution with this mean and standard deviation."""
    if mean <= 0:
        return 0.0
    if sd <= 0:
        return float(mean)
    sigma2 = math.log(1.0 + (sd / mean) ** 2)
    mu = math.log(mean) - 0.5 * sigma2
    return float(rng.lognormal(mu, math.sqrt(sigma2)))


def sample_subject(subject_id: int, seed: int = 0, population: PopulationParams | None = None) -> Subject:
    """The subject ``subject_id`` of the population drawn with ``seed`` (deterministic)."""
    pop = population or PopulationParams()
    if subject_id < 0 or seed < 0:
        raise ValueError("subject_id and seed must be non-negative")
    rng = np.random.default_rng([int(seed), int(subject_id), 0x5B1EC7])
    handedness = "left" if rng.random() < pop.left_handed_p else "right"
    ln = lognormal_from_mean_sd
    hes_p = pop.hesitation_mean_p
    if hes_p > 0 and pop.hesitation_sd_p > 0:
        # Beta distribution with the given mean and sd (clipped to a valid one).
        var = min(pop.hesitation_sd_p ** 2, 0.9 * hes_p * (1 - hes_p)) if hes_p < 1 else 0.0
        if var > 0:
            k = hes_p * (1 - hes_p) / var - 1
            hes_p = float(rng.beta(hes_p * k, (1 - hes_p) * k))
    return Subject(
        subject_id=int(subject_id),
        handedness=handedness,
        peak_speed_mps=max(0.05, ln(rng, pop.speed_mean_mps, pop.speed_sd_mps)),
        peak_ang_speed_dps=max(20.0, ln(rng, pop.ang_speed_mean_dps, pop.ang_speed_sd_dps)),
        reaction_s=min(2.0, ln(rng, pop.reaction_mean_s, pop.reaction_sd_s)),
        tremor_mm=ln(rng, pop.tremor_mean_mm, pop.tremor_sd_mm),
        pos_sd_m=ln(rng, pop.pos_sd_mean_m, pop.pos_sd_sd_m),
        yaw_sd_deg=ln(rng, pop.yaw_sd_mean_deg, pop.yaw_sd_sd_deg),
        depth_bias_m=float(rng.normal(pop.depth_bias_mean_m, pop.depth_bias_sd_m)),
        depth_noise_m=ln(rng, pop.depth_noise_mean_m, pop.depth_noise_sd_m),
        hesitation_p=float(hes_p),
    )

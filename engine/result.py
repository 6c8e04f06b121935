"""Typed, JSON-serialisable records that leave the engine (results and progress reports)."""

from __future__ import annotations

from pydantic import BaseModel, Field


class AngleEstimate(BaseModel):
    """One angle-of-repose method: mean and spread over its sectors, views or flanks."""

    method: str
    mean_deg: float
    sd_deg: float
    n: int
    values_deg: list[float] = Field(default_factory=list)


class PileProfile(BaseModel):
    """Pile surface height h(r) on the cylinder axis, averaged over sectors (mm)."""

    r_mm: list[float]
    h_mm: list[float]


class StageRecord(BaseModel):
    name: str
    end_reason: str  # the stop condition that ended it, or "time cap"
    sim_time_s: float  # simulated seconds spent in the stage
    wall_s: float
    steps: int


class Progress(BaseModel):
    """What a long run reports while it goes (passed to a ``progress`` callback)."""

    stage: str
    stage_index: int
    n_stages: int
    sim_time_s: float  # simulated time since the start of the run
    sim_time_estimate_s: float  # expected total simulated time (caps where unknown)
    n_particles: int
    sphere_steps_per_s: float
    fraction: float  # 0..1, rough


class StackingResult(BaseModel):
    """The outcome of one stacking-angle (cylinder-lifting) simulation and how it was made."""

    kind: str = "stacking_angle"
    angle_deg: float  # headline angle: the mean of the method named by angle_method
    angle_sd_deg: float
    angle_method: str  # "silhouette" (as the lab's side photo) or "surface"
    surface: AngleEstimate
    silhouette: AngleEstimate
    height_ratio_angle_deg: float  # atan(2H/D), a sanity bound
    pile_height_mm: float
    pile_base_radius_mm: float
    profile: PileProfile
    n_generated: int  # clumps the factory made
    n_in_pile: int
    n_loose: int  # on the plate but not part of the pile (rolled away)
    n_removed: int  # left the plate and were deleted
    n_on_tube: int = 0  # lay across the tube's top rim and were lifted away with it
    n_spilled: int  # outside the cylinder when the fill ended
    stages: list[StageRecord]
    steps: int
    dt_s: float
    wall_s: float
    sphere_steps_per_s: float
    preset: str
    protocol: str = ""  # the test this run made (engine.scenes.presets.protocol_of)
    preset_settings: dict
    model_spec: dict
    parameters: dict[str, float]
    seed: int
    engine_version: str
    files: dict[str, str] = Field(default_factory=dict)


class ReplicateSummary(BaseModel):
    """Replicates of one setting (seeds seed, seed+1, ...): the mean angle and its uncertainty.

    With ``target_se_deg`` set, seeds were added one at a time (after ``min_replicates``) until
    the standard error of the mean, sd / sqrt(n), fell to the target or ``max_replicates`` ran
    (``stop_reason`` says which). ``runs`` holds every replicate's full record.
    """

    kind: str = "stacking_angle_replicates"
    angle_deg: float  # mean of the replicates' headline angles
    sd_deg: float  # sample sd of the replicates (NaN for one run)
    se_deg: float  # sd / sqrt(n)
    n: int
    angles_deg: list[float]
    seeds: list[int]
    # per replicate, each measurement ("angle_deg", "silhouette_deg", "surface_deg",
    # "height_ratio_angle_deg"), and their means
    values_deg: dict[str, list[float]]
    means_deg: dict[str, float]
    target_se_deg: float | None = None
    min_replicates: int
    max_replicates: int
    stop_reason: str
    runs: list[StackingResult]

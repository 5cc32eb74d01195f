"""What flies a closed-loop flight: the methods compared, and the rules an ablation switches off.

A method is a stack: which services run and how (the reliability student, the mapping's layers,
the planner). An ablation switches off one rule of the shipped stack by its configuration, so
the flight runs the same code with that rule absent. Hard safety rules of the gateway (stale
plans, limits, NaN, jumps, geofence, tracking error) are never ablated.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Literal

from trustnav_gateway.supervisor import SupervisorConfig
from trustnav_mapping.config import MappingConfig
from trustnav_planner.plan import PlannerConfig


@dataclass(frozen=True)
class Method:
    """One row of the comparison.

    reliability: the reliability service runs (its F_I feeds every diffusion planner).
    mapping: 'full' (depth plus the student's map: virtual obstacles, soft layer), 'depth'
        (stereo depth only, every pixel clears free space) or None (no mapping service: the
        planner plans without an ESDF and the gateway flies without its occupancy check).
    planner: 'diffusion' (a checkpoint variant) or 'search' (the expert's minimum-cost search on
        the map's occupied voxels and the room's faces, replanned like the planner).
    checkpoint: the diffusion variant's folder under the planner's checkpoints.
    rank_by_reliability: candidates ranked also by C_safe on the reliability map (w_safe).
    guidance: CHOMP/goal/perception guidance of the sampler."""

    name: str
    description: str
    reliability: bool
    mapping: Literal["full", "depth"] | None
    planner: Literal["diffusion", "search"]
    checkpoint: str | None = None
    rank_by_reliability: bool = False
    guidance: bool = True


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method(
            "ours",
            "the shipped stack: reliability student, two-layer map, guided diffusion planner",
            reliability=True,
            mapping="full",
            planner="diffusion",
            checkpoint="ego",
            rank_by_reliability=True,
        ),
        Method(
            "ours-no-reliability",
            "the same planner trained without F_S, on the depth-only map",
            reliability=True,
            mapping="depth",
            planner="diffusion",
            checkpoint="ego-no-reliability",
        ),
        Method(
            "visual-only",
            "image features only (NoMaD-like): no map, no guidance, no occupancy check",
            reliability=True,
            mapping=None,
            planner="diffusion",
            checkpoint="visual-only",
            guidance=False,
        ),
        Method(
            "classical-depth",
            "the expert's search on the depth-only map",
            reliability=False,
            mapping="depth",
            planner="search",
        ),
        Method(
            "classical-reliability",
            "the expert's search on our two-layer map (hard layer)",
            reliability=True,
            mapping="full",
            planner="search",
        ),
    )
}


@dataclass(frozen=True)
class Ablation:
    """A rule of the shipped stack and the configuration that switches it off.

    planner / sampler / mapping / supervisor: field overrides of PlannerConfig, SamplerConfig,
    MappingConfig and SupervisorConfig. occupancy_check: False keeps the ESDF from the gateway."""

    name: str
    group: str
    rule: str
    planner: dict[str, Any] = field(default_factory=dict)
    sampler: dict[str, Any] = field(default_factory=dict)
    mapping: dict[str, Any] = field(default_factory=dict)
    supervisor: dict[str, Any] = field(default_factory=dict)
    occupancy_check: bool = True
    planner_geofence: bool = True


ABLATIONS: dict[str, Ablation] = {
    a.name: a
    for a in (
        # Planner: how the candidates are ranked (choose_candidate's tiers and the score terms).
        Ablation("rank-safe", "planner-ranking", "C_safe (w_safe) in the score", {"w_safe": 0.0}),
        Ablation(
            "rank-unobserved",
            "planner-ranking",
            "the unobserved share (w_unobserved) in the score",
            {"w_unobserved": 0.0},
        ),
        Ablation(
            "tier-seen",
            "planner-ranking",
            "the tier of candidates mostly in observed space",
            {"max_unobserved_share": 1.0},
        ),
        Ablation(
            "tier-margin",
            "planner-ranking",
            "the tier of candidates clear by the margin beyond the radius",
            {"clearance_margin_m": 0.0},
        ),
        Ablation(
            "tier-flyable",
            "planner-ranking",
            "the tier of candidates within the vehicle's speed and acceleration limits",
            {"max_speed_mps": 1e6, "max_accel_mps2": 1e6},
        ),
        # Planner: what becomes a candidate, and what the plan is fitted to.
        Ablation(
            "guidance",
            "planner-candidates",
            "CHOMP, goal and perception guidance of the sampler",
            sampler={"guidance": False},
        ),
        Ablation(
            "terminal-approach",
            "planner-candidates",
            "the minimum-jerk approach candidate near the goal",
            {"terminal_approach_m": 0.0},
        ),
        Ablation(
            "smoothing-end",
            "planner-candidates",
            "the smoothing fit holding each candidate's end point",
            {"smoothing_end": 0.0},
        ),
        Ablation(
            "height-first",
            "planner-candidates",
            "sub-goals that make the goal's height difference first (else on the straight line)",
            {"subgoal_height_first": False},
        ),
        Ablation(
            "stop-short",
            "planner-candidates",
            "the chosen plan brought to rest before its first unsafe waypoint when no candidate "
            "is clear and within the limits",
            {"stop_short": False},
        ),
        Ablation(
            "route-subgoals",
            "planner-candidates",
            "sub-goals along a route around the hard layer's obstacles",
            {"route_subgoals": False},
        ),
        Ablation(
            "warm-start",
            "planner-candidates",
            "the warm start from the previous plan",
            {"warm_start": False},
        ),
        Ablation(
            "planner-geofence",
            "planner-candidates",
            "the room's faces known to the planner (its geofence in the hard layer)",
            planner_geofence=False,
        ),
        # Mapping heuristics.
        Ablation(
            "slabs",
            "mapping",
            "virtual obstacles as slabs about the plane around a region (else the border rule)",
            mapping={"virtual_start": "border"},
        ),
        Ablation(
            "floor-slab",
            "mapping",
            "the glossy-floor slab (unreliable pixels reading the floor or below it)",
            mapping={"floor_z_m": None},
        ),
        Ablation(
            "reading-end",
            "mapping",
            "virtual points ending just past the pixel's own reading (else at far_m)",
            mapping={"virtual_end": "far"},
        ),
        Ablation(
            "guesses",
            "mapping",
            "virtual points no slab places weighed as guesses, cleared by one reliable look",
            mapping={"weight_guess": 1.0, "guess_free_below": None},
        ),
        Ablation(
            "decay-keep",
            "mapping",
            "voxels near the vehicle kept from decay",
            mapping={"decay_keep_m": 0.0},
        ),
        # Gateway rules beyond the hard safety ones.
        Ablation(
            "occupancy-check",
            "supervisor",
            "plans refused through occupied voxels of the ESDF, the flown plan re-checked",
            occupancy_check=False,
        ),
        Ablation(
            "occupancy-clearance",
            "supervisor",
            "plans refused also through a voxel next to an obstacle (0.1 m)",
            supervisor={"occupancy_clearance_m": 0.0},
        ),
        Ablation(
            "look-when-blocked",
            "supervisor",
            "rule 9: a vehicle held by refusals turns to look where plans were blocked",
            supervisor={"look_when_blocked": False},
        ),
        Ablation(
            "escape-radius",
            "supervisor",
            "an occupied stretch at the start of a plan let through to fly out of it",
            supervisor={"escape_radius_m": 0.0},
        ),
    )
}

ABLATION_GROUPS: dict[str, tuple[str, ...]] = {}
for _a in ABLATIONS.values():
    ABLATION_GROUPS[_a.group] = (*ABLATION_GROUPS.get(_a.group, ()), _a.name)


class UnknownName(ValueError):
    """A method, ablation or group that does not exist; the message lists the known ones."""


def resolve_ablation(name: str) -> tuple[Ablation, ...]:
    """The ablations one --ablate value switches off together: a rule, or 'group:NAME'."""
    if name.startswith("group:"):
        group = name.removeprefix("group:")
        if group not in ABLATION_GROUPS:
            raise UnknownName(
                f"unknown ablation group {group!r}; known: {', '.join(sorted(ABLATION_GROUPS))}"
            )
        return tuple(ABLATIONS[n] for n in ABLATION_GROUPS[group])
    if name not in ABLATIONS:
        raise UnknownName(
            f"unknown ablation {name!r}; known: {', '.join(ABLATIONS)} (or group:NAME, groups: "
            f"{', '.join(sorted(ABLATION_GROUPS))}); see --list-ablations"
        )
    return (ABLATIONS[name],)


def method(name: str) -> Method:
    if name not in METHODS:
        raise UnknownName(f"unknown method {name!r}; known: {', '.join(METHODS)}")
    return METHODS[name]


@dataclass(frozen=True)
class StackConfig:
    """The configuration of every stage for one flight: the shipped defaults (as the demo runs
    them), then the method's choices, then the ablations' overrides."""

    planner: PlannerConfig
    mapping: MappingConfig
    supervisor: SupervisorConfig
    occupancy_check: bool


def stack_config(
    m: Method,
    ablations: tuple[Ablation, ...],
    base_planner: PlannerConfig,
    base_supervisor: SupervisorConfig,
    planner_geofence: tuple[tuple[float, ...], tuple[float, ...]] | None,
) -> StackConfig:
    """Compose the stage configurations of one flight (see StackConfig)."""
    sampler_overrides: dict[str, Any] = {"guidance": m.guidance}
    planner_overrides: dict[str, Any] = {}
    if not m.rank_by_reliability:
        planner_overrides["w_safe"] = 0.0
    mapping_overrides: dict[str, Any] = {}
    supervisor_overrides: dict[str, Any] = {}
    occupancy = m.mapping is not None
    fence = planner_geofence
    for a in ablations:
        planner_overrides.update(a.planner)
        sampler_overrides.update(a.sampler)
        mapping_overrides.update(a.mapping)
        supervisor_overrides.update(a.supervisor)
        occupancy &= a.occupancy_check
        if not a.planner_geofence:
            fence = None
    if fence is not None:
        planner_overrides.update(geofence_min=tuple(fence[0]), geofence_max=tuple(fence[1]))
    else:
        planner_overrides.update(geofence_min=None, geofence_max=None)
    sampler = replace(base_planner.sampler, **sampler_overrides)
    planner = replace(base_planner, sampler=sampler, **planner_overrides)
    mapping = MappingConfig(**{**MappingConfig().model_dump(), **mapping_overrides})
    supervisor = replace(base_supervisor, **supervisor_overrides)
    return StackConfig(planner, mapping, supervisor, occupancy)

"""Trajectory evaluation: the SLAM benchmark's relation metric; a team run against ground truth."""

from .relations import (
    RelationResult,
    evaluate_relations,
    evaluate_relations_files,
    load_relations,
)
from .team import TeamEvaluation, evaluate_team

__all__ = [
    "RelationResult",
    "evaluate_relations",
    "evaluate_relations_files",
    "load_relations",
    "TeamEvaluation",
    "evaluate_team",
]

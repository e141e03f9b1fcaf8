"""Trajectory evaluation: the SLAM benchmark's relation metric."""

from .relations import (
    RelationResult,
    evaluate_relations,
    evaluate_relations_files,
    load_relations,
)

__all__ = ["RelationResult", "evaluate_relations", "evaluate_relations_files", "load_relations"]

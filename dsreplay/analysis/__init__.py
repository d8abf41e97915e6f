"""Analysis layer: interaction segments, convergence, batch Theta*, persistent excitation."""

from dsreplay.analysis.analyze import (
    Analysis,
    AnalysisConfig,
    SegmentReport,
    analyze,
    robot_theta_samples,
)
from dsreplay.analysis.convergence import Convergence, segment_convergence
from dsreplay.analysis.estimate import BatchEstimate, estimate_theta_star
from dsreplay.analysis.pe import PEReport, gram, pe_report, sliding_pe
from dsreplay.analysis.segments import Segment, gate_segments, interaction_segments

__all__ = [
    "Analysis",
    "AnalysisConfig",
    "BatchEstimate",
    "Convergence",
    "PEReport",
    "Segment",
    "SegmentReport",
    "analyze",
    "estimate_theta_star",
    "gate_segments",
    "gram",
    "interaction_segments",
    "pe_report",
    "robot_theta_samples",
    "segment_convergence",
    "sliding_pe",
]

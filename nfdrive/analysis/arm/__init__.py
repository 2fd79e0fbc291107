"""An arm's analysis: its summary and the paper's figs. 7-9."""

from nfdrive.analysis.arm.figures import ARM_FIGURE_FILES, write_arm_figures
from nfdrive.analysis.arm.summary import ArmStopEvent, ArmSummary, summarize_arm

__all__ = ["ARM_FIGURE_FILES", "ArmStopEvent", "ArmSummary", "summarize_arm", "write_arm_figures"]

"""A mobile base's analysis: its summary and the paper's figs. 2-5."""

from nfdrive.analysis.planar.figures import FIGURE_FILES, write_figures
from nfdrive.analysis.planar.summary import StopEvent, Summary, summarize

__all__ = ["FIGURE_FILES", "StopEvent", "Summary", "summarize", "write_figures"]

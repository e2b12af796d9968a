"""Figures and reports (matplotlib is imported only when a figure is made)."""

from .figures import pulse_figure, pulse_trend_figure, trend_figure

__all__ = ["pulse_figure", "pulse_trend_figure", "trend_figure"]

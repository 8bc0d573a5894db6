"""The report of a reconstruction: ``write_report(result, DIR / "report.html")`` (``ggpt.report.html``)."""

from ggpt.report.html import build_report, write_report

__all__ = ["build_report", "write_report"]

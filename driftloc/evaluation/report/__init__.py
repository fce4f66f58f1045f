"""The tables and figures of evaluations: one report's ``summary.md`` (:mod:`.summary`), its
figures (:mod:`.figures`) and the directory that holds them with ``runs.csv`` and ``config.json``
(:func:`write_report`); the tables of ``docs/evaluation.md`` from two reports (:mod:`.page`,
:mod:`.honest`, :mod:`.series`; the page is filled by ``python docs/evaluation_page.py``). Cells
both show are :mod:`.cells`, number and table formatting :mod:`.format`."""

from driftloc.evaluation.report.figures import write_figures
from driftloc.evaluation.report.summary import summary_markdown
from driftloc.evaluation.report.write import write_report

__all__ = ["summary_markdown", "write_figures", "write_report"]

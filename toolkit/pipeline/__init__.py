"""The pipeline: one function per stage, each taking paths and an options object and returning a result.

>>> from toolkit import pipeline
>>> pipeline.convert(["trial/"], "trial.mcap", pipeline.ConvertOptions(subject="s01"))       # doctest: +SKIP
>>> pipeline.process("trial.mcap", "trial.est.mcap", pipeline.ProcessOptions(estimators=["seed"]))  # +SKIP
>>> pipeline.evaluate("trial.est.mcap").evaluation.overall                                 # doctest: +SKIP
>>> pipeline.view("trial.est.mcap", "trial.rrd")                                           # doctest: +SKIP
>>> pipeline.export("trial.est.mcap", "trial-parquet/")                                    # doctest: +SKIP

Inputs are a path or several (files, folders, globs; :mod:`toolkit.inputs`).  Errors are those of
:mod:`toolkit.errors`; they name the file or the option (parameter) at fault.  Long stages report to the
options' ``progress`` (:mod:`toolkit.progress`).  The command line is a thin layer over these functions.
"""

from toolkit.pipeline.convert import ConvertOptions, ConvertResult, convert
from toolkit.pipeline.evaluate import EvaluateOptions, EvaluateResult, evaluate
from toolkit.pipeline.export import ExportOptions, ExportResult, export
from toolkit.pipeline.process import ProcessOptions, ProcessReport, process
from toolkit.pipeline.view import ViewOptions, ViewResult, view

__all__ = [
    "ConvertOptions", "ConvertResult", "convert",
    "ProcessOptions", "ProcessReport", "process",
    "EvaluateOptions", "EvaluateResult", "evaluate",
    "ViewOptions", "ViewResult", "view",
    "ExportOptions", "ExportResult", "export",
]

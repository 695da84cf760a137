"""The cross-model comparison: studies, resumable parallel runs, reports.

    from comparison import load_study, run_study, write_report
    study = load_study("studies/onboard.toml")
    run_study(study, "runs/onboard")
    write_report("runs/onboard")
"""
from comparison.reading.report import write_report
from comparison.running.runner import run_study
from comparison.running.study import Study, StudyError, load as load_study

__all__ = ["Study", "StudyError", "load_study", "run_study", "write_report"]

"""The cross-model comparison: studies, resumable parallel runs, reports.

    from agent.compare import load_study, run_study, write_report
    study = load_study("studies/onboard.toml")
    run_study(study, "runs/onboard")
    write_report("runs/onboard")
"""
from agent.compare.report import write_report
from agent.compare.runner import run_study
from agent.compare.study import Study, StudyError, load as load_study

__all__ = ["Study", "StudyError", "load_study", "run_study", "write_report"]

"""The paper's photo cases (its code release's folder format): run, save, grade D / A / P."""

from .format import Case, CaseFormatError, Turn, discover_cases, label_from_name, load_case
from .runner import (ANSWERS_FILE, CaseRecord, CasesReport, GradeRecord, TurnRecord, TypeRow,
                     load_answers, run_case, run_cases, summarize)

__all__ = [
    "ANSWERS_FILE", "Case", "CaseFormatError", "CaseRecord", "CasesReport", "GradeRecord",
    "Turn", "TurnRecord", "TypeRow", "discover_cases", "label_from_name", "load_answers",
    "load_case", "run_case", "run_cases", "summarize",
]

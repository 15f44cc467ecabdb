"""Exercises of every lesson: specifications shared by the check cells and the grader.

Use in a notebook's check cell::

    from rlcourse.exercises import check
    check("discounted_returns", discounted_returns)
"""

from __future__ import annotations

from rlcourse.exercises.check import check, run_check
from rlcourse.exercises.spec import Case, Exercise

__all__ = ["Case", "Exercise", "all_exercises", "check", "exercises_for_lesson", "get_exercise",
           "run_check"]


def all_exercises() -> dict[str, Exercise]:
    """Every exercise of the course, by name: the ``EXERCISES`` of each ``lessonNN`` module."""
    import importlib
    import pkgutil

    import rlcourse.exercises as package

    exercises: dict[str, Exercise] = {}
    for module_info in sorted(pkgutil.iter_modules(package.__path__), key=lambda m: m.name):
        if module_info.name.startswith("lesson"):
            module = importlib.import_module(f"{package.__name__}.{module_info.name}")
            for exercise in module.EXERCISES:
                if exercise.name in exercises:
                    raise RuntimeError(f"two exercises are called {exercise.name!r}")
                exercises[exercise.name] = exercise
    return exercises


def get_exercise(name: str) -> Exercise:
    """The exercise called ``name``; a clear error listing the valid names otherwise."""
    exercises = all_exercises()
    if name not in exercises:
        raise KeyError(f"unknown exercise {name!r}; exercises are: {', '.join(sorted(exercises))}")
    return exercises[name]


def exercises_for_lesson(lesson: str) -> list[Exercise]:
    """The exercises of lesson ``lesson`` (a notebook stem such as ``02_reinforce``)."""
    return [e for e in all_exercises().values() if e.lesson == lesson]

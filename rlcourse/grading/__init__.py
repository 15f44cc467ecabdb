"""The instructor's side of the exercises: release the student notebooks, grade submissions.

- ``rlcourse.grading.release.release`` turns ``solutions/`` into ``exercises/``;
- ``rlcourse.grading.grade.grade`` runs submitted notebooks in a sandbox
  (``rlcourse.grading.sandbox``) and writes ``grades.csv`` and per-student feedback;
- ``rlcourse.grading.cli`` adds both as ``rlcourse release`` and ``rlcourse grade``.

(``grade`` is not re-exported here: the attribute would clash with the ``grade`` submodule.)
"""

"""``python -m rlcourse`` runs the command line."""

from rlcourse.cli import main

raise SystemExit(main())

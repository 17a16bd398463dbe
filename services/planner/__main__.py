"""`python -m services.planner`: run the planner service (see services/planner/node.py)."""

from services.planner.node import main

raise SystemExit(main())

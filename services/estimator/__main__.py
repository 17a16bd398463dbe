"""`python -m services.estimator --lcm-url URL`: run the estimator node."""
from services.estimator.node import main

raise SystemExit(main())

from services.scenario.cli import main

raise SystemExit(main())

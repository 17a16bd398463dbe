"""`make bench`: every services/bench/*_bench.py module's run() -> dict, printed as JSON and a table."""

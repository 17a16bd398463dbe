"""Timing monitor: per-channel rates and jitter, sensor -> command latency, and each service's
compute time against its budget (docs/CONTRACTS.md, "Timing budgets"). Pure core in core.py."""

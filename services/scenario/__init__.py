"""The scenario command of docs/CONTRACTS.md: run the multi-process stack headless, write a JSON report."""

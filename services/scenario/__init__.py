"""The scenario command of ARCHITECTURE.md: run the multi-process stack headless, write a JSON report."""

"""Benchmarks: scripts that start the service for real and print tables (never run by the tests)."""

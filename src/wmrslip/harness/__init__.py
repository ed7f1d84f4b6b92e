"""Harness: builds and loads the generated C, simulates, cross-checks, reports."""

"""Symbolic design of the observer-based adaptive WMR controller (SymPy only).

Nothing here imports from `codegen` or `harness`; data flows down.
"""

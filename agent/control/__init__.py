"""Deadlock-aware controller: pure math, no transport or I/O."""

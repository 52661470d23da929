"""Benchmarks and in-process harnesses that join several roles.

Each script writes one flat JSON object with ``--json OUT`` and prints a
one-line summary. Tests may import helpers from here.
"""

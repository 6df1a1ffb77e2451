"""Verification of the solvers against known answers (issue 6, docs/validation.md).

Each check computes a measured value and states the expected one and the tolerance that counts
as agreement; ``rfasim validate`` runs them and writes the tables of docs/validation.md.
"""

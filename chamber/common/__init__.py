"""Helpers every layer may use: the one-line error, ids, input and output files."""

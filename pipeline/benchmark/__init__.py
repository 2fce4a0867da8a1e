"""Benchmark rules shared by the server and any other front end: which sequences form the ranked set, how
rows are ranked, when an upload is a copy of the ground truth or of an earlier upload, and which sequence a
trajectory's stamps belong to. Pure functions over plain data (no web, no database)."""

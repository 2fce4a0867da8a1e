"""The benchmark, shared by the server, the viewer and the CLI: the scoring policy (policy.py: ground truth,
extrinsic, alignment, diverged rule), which sequences form the ranked set and how rows are ranked
(ranking.py), when an upload copies the ground truth or an earlier upload (guards.py), and which sequence a
trajectory's stamps belong to (suggest.py). Plain data in and out (no web, no database)."""

"""Compositions of the stack's cores in one process, used by the tools, the evaluation and
the tests alike: ``closed_loop`` (sim -> estimator -> terrain -> planner, lock-step, with the
user's goals) and ``offline`` (``rca sim --record``: sim -> estimator into a session).  No
service of its own: each core stays in its service's package."""

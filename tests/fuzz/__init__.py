"""Seeded generators of hostile inputs: message streams for the live node
(``streams``) and mutated files for the commands (``mutate``, ``commands``).
Every generator takes a ``random.Random``: one seed, one sequence of cases."""

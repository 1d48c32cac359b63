"""`worm-sweep`: design and training studies as Ray Tune trials.

`spec` reads and validates a SPEC YAML, `trial` is the Tune trainable, `methods` is the one adapter
to the project's drive methods and config schema (the only module here that imports `agents` or
`worm_env`), `results` writes the table, the best machine and the plots, `cli` is the command.
"""

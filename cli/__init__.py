"""The `rlqr` command line, on top of everything else: it starts the API (`app`) and the worker
(`worker`), manages keys and databases, talks to a running service, and runs the experiments."""

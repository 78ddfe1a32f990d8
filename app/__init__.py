"""rlqr service: the API, the CLI and (from issue 4 on) the worker's shared pieces."""

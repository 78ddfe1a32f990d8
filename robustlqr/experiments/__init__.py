"""The paper's experiments, reproduced: each module has a `main(argv)` run by `rlqr experiment`."""

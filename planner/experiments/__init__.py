"""Experiments: sweeps of scenarios x seeds x hyperparameters (`sweep`) and the paper's figures
reproduced through them (`reproduce`)."""

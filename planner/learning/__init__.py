"""The learned planner: the DQN (`dqn`), its named hyperparameter sets (`presets`), checkpoints
(`checkpoint`), and `planner train` (`train`, its torch-free arguments in `train_args`)."""

"""The learned planner: the DQN (`dqn`), its named hyperparameter sets (`presets`), checkpoints
(`checkpoint`), and `planner train` (`train`, its torch-free arguments in `train_args`)."""

# States per slot of the general planner's beam (`general_beam`): torch-free, for the CLI's parser.
# 16: on the 200 held-out scenarios a mean gap of 8.3% against the greedy rollout's 21.3% (8: 9.4%),
# about 1 s to plan the generator's largest field with the batched encoder (0.85-0.95 s of CPU on
# 8 nodes, 20 x 20, tau 150: benchmarks/bench_general.py --beam); 1: the greedy rollout.
DEFAULT_GENERAL_BEAM = 16

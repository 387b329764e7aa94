"""The learned planner: the DQN (`dqn`), its named hyperparameter sets (`presets`), checkpoints
(`checkpoint`), and `planner train` (`train`, its torch-free arguments in `train_args`)."""

# States per slot of the general planner's beam (`general_beam`): torch-free, for the CLI's parser.
# 8: on 40 held-out scenarios a mean gap of 11% against the greedy rollout's 22%, about 1 s to plan
# the generator's largest field (benchmarks/bench_general.py --beam); 1: the greedy rollout.
DEFAULT_GENERAL_BEAM = 8

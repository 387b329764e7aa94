"""The learned planner: the DQN (`dqn`), its named hyperparameter sets (`presets`), checkpoints
(`checkpoint`), and `planner train` (`train`, its torch-free arguments in `train_args`)."""

# States per slot of the general planner's beam (`general_beam`): torch-free, for the CLI's parser.
# 16: on the 200 held-out scenarios a mean gap of 6.3% against the greedy rollout's 17.3% (8: 7.8%,
# 24: 5.6%), 0.75-0.79 s of CPU to plan the generator's largest field (8 nodes, 20 x 20, tau 150:
# benchmarks/bench_general.py --beam), and the least width that meets every preset target; 1: the
# greedy rollout.
DEFAULT_GENERAL_BEAM = 16

# States of `auto`'s local search (`planner.search.local.improve`) around the general beam's plan
# (`--general-polish`, `--policy general`): on the 200 held-out scenarios it takes the beam of 16's
# mean gap from 6.3% to 4.45% for 0.33 s more CPU on average (1.46 s in all on the largest
# fields); 0: the beam's plan as it is.
DEFAULT_GENERAL_POLISH = 30_000
